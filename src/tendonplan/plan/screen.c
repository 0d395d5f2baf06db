/* The collision screen of tendonplan.plan.fast_collision, in C, for the compiled state kernel.
 *
 * The kernel (plan/validity.py StateKernel) writes, per state, the base-frame pose of every
 * joint that carries a sphere or a capsule (R row-major, then p: 12 values). From them this
 * file places the spheres and the capsules and proves what it can, with the same bounds as the
 * numpy path (the module docstring of fast_collision.py):
 *   - a sphere of radius R (slack included) keeps its margin to a scene part when, for some grid
 *     node n, slack(n) - R > |x - n|. The nearest node is tried first; a sphere it does not clear
 *     tries the 8 corners of the grid cell around x (each is a valid bound, d being 1-Lipschitz;
 *     the best of them is much closer to d(x) near a surface than the nearest node alone);
 *   - a self pair clears when its capsules' bounding spheres, or else their segments, are
 *     farther apart than the radii and the pair's margin (Ericson 5.1.9, as segment_distances).
 * A state is free when every sphere and every self pair is cleared; otherwise the world pairs
 * that no proof covers are marked open, for coal to decide. NaN anywhere clears nothing.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Read-only once built: calls from several threads may share one. */
typedef struct {
  int32_t world_pairs;   /* width of a row of `open` */
  int32_t parts;         /* scene parts (structure, cables) */
  /* spheres, grouped by geometry: a group shares its joint, its fields and its world pairs */
  int32_t groups;
  const int32_t* group_first;   /* [groups + 1] first sphere of each group, then S */
  const int32_t* group_pose;    /* [groups] which pose of the row the geometry rides on */
  const int64_t* group_offset;  /* [parts][groups] start of the geometry's slack field per part */
  const int32_t* group_pair;    /* [parts][groups] world pair to open when not cleared, or -1 */
  const double* sphere_local;   /* [S][3] centre in the joint frame */
  const float* sphere_radius;   /* [S] radius + SLACK_M */
  const float* slack;           /* every field, flat */
  double origin[3];
  double spacing;
  double inverse;               /* 1 / spacing, as Grid.nearest */
  int64_t shape[3];
  /* capsules and self pairs */
  int32_t capsules;
  const int32_t* capsule_pose;  /* [G] */
  const double* capsule_ends;   /* [G][6] a then b, in the joint frame */
  int32_t self_pairs;
  const int32_t* pair_first;    /* [P] capsule index */
  const int32_t* pair_second;   /* [P] */
  const double* pair_sphere2;   /* [P] squared reach of the bounding spheres */
  const double* pair_reach;     /* [P] radii + margin + SLACK_M */
  const int32_t* pair_world;    /* [P] world pair index */
} tp_screen;

static void place(const double* pose, const double* local, double* out) {
  const double* R = pose;
  const double* p = pose + 9;
  for (int a = 0; a < 3; ++a)
    out[a] = p[a] + R[3 * a] * local[0] + R[3 * a + 1] * local[1] + R[3 * a + 2] * local[2];
}

static int64_t clamp_index(double k, int64_t n) {
  if (!(k >= 0.0)) return 0; /* NaN too: any node gives a valid bound */
  if (k > (double) (n - 1)) return n - 1;
  return (int64_t) k;
}

/* Where a sphere centre x falls in the grid: its cell coordinates u, nearest node and the
 * squared distance to it, computed once for every scene part. */
typedef struct {
  double u[3];
  int64_t near;
  double near_gap2;
} tp_cell;

static int64_t flat(const tp_screen* s, const int64_t* i) {
  return (i[0] * s->shape[1] + i[1]) * s->shape[2] + i[2];
}

static double gap2_to(const tp_screen* s, const double* u, const int64_t* i) {
  double gap2 = 0.0;
  for (int a = 0; a < 3; ++a) {
    double d = (u[a] - (double) i[a]) * s->spacing;
    gap2 += d * d;
  }
  return gap2;
}

static void locate(const tp_screen* s, const double* x, tp_cell* cell) {
  int64_t near[3];
  for (int a = 0; a < 3; ++a) {
    cell->u[a] = (x[a] - s->origin[a]) * s->inverse;
    near[a] = clamp_index(floor(cell->u[a] + 0.5), s->shape[a]);
  }
  cell->near = flat(s, near);
  cell->near_gap2 = gap2_to(s, cell->u, near);
}

static int clears(float value, float radius, double gap2) {
  float room = value - radius;
  return room > 0.0f && (double) (room * room) > gap2;
}

/* The nearest node's bound, else the best of the cell's 8 corners. */
static int sphere_clears(const tp_screen* s, const float* field, float radius, const tp_cell* cell) {
  if (clears(field[cell->near], radius, cell->near_gap2)) return 1;
  int64_t low[3], high[3];
  for (int a = 0; a < 3; ++a) {
    double f = floor(cell->u[a]);
    low[a] = clamp_index(f, s->shape[a]);
    high[a] = clamp_index(f + 1.0, s->shape[a]);
  }
  for (int c = 0; c < 8; ++c) {
    int64_t i[3] = {(c & 1) ? high[0] : low[0], (c & 2) ? high[1] : low[1], (c & 4) ? high[2] : low[2]};
    if (clears(field[flat(s, i)], radius, gap2_to(s, cell->u, i))) return 1;
  }
  return 0;
}

static double dot3(const double* a, const double* b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

static double clip01(double x) { return x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x); }

/* segment_distances (robot/selfcollision.py), branch for branch. */
static double segment_distance(const double* p1, const double* q1, const double* p2, const double* q2) {
  const double tiny = 1e-18;
  double d1[3], d2[3], r[3], gap[3];
  for (int a = 0; a < 3; ++a) {
    d1[a] = q1[a] - p1[a];
    d2[a] = q2[a] - p2[a];
    r[a] = p1[a] - p2[a];
  }
  double a = dot3(d1, d1), e = dot3(d2, d2), f = dot3(d2, r), c = dot3(d1, r), b = dot3(d1, d2);
  double denom = a * e - b * b;
  double s = 0.0, t = 0.0;
  double big = a * e > tiny ? a * e : tiny;
  if (denom > tiny * big) s = clip01((b * f - c * e) / denom);
  if (!(a > tiny)) s = 0.0;
  if (e > tiny) t = (b * s + f) / e;
  if (t < 0.0) s = a > tiny ? clip01(-c / a) : 0.0;
  if (t > 1.0) s = a > tiny ? clip01((b - c) / a) : 0.0;
  t = clip01(t);
  for (int k = 0; k < 3; ++k) gap[k] = (p1[k] + d1[k] * s) - (p2[k] + d2[k] * t);
  return sqrt(dot3(gap, gap));
}

/* Per row of Y (the joint poses of a state, rows `row_width` apart): free_[k] = 1 when every
 * proof holds, else 0 and open[k][pair] = 1 for each world pair that coal must check. */
int tp_screen_rows(const tp_screen* s, int rows, int row_width, const double* Y, uint8_t* open,
                   uint8_t* free_) {
  double ends[6 * (s->capsules > 0 ? s->capsules : 1)]; /* the placed capsule ends, a then b */
  for (int k = 0; k < rows; ++k) {
    const double* poses = Y + (int64_t) k * row_width;
    uint8_t* row_open = open + (int64_t) k * s->world_pairs;
    memset(row_open, 0, (size_t) s->world_pairs);
    int all = 1;
    for (int g = 0; g < s->groups; ++g) {
      int32_t first = s->group_first[g], end = s->group_first[g + 1];
      const double* pose = poses + 12 * s->group_pose[g];
      for (int j = first; j < end; ++j) {
        double x[3];
        tp_cell cell;
        place(pose, s->sphere_local + 3 * j, x);
        locate(s, x, &cell);
        for (int part = 0; part < s->parts; ++part) {
          int64_t at = (int64_t) part * s->groups + g;
          int32_t pair = s->group_pair[at];
          if (pair < 0 || row_open[pair]) continue; /* nothing to prove, or coal checks it anyway */
          if (!sphere_clears(s, s->slack + s->group_offset[at], s->sphere_radius[j], &cell)) {
            row_open[pair] = 1;
            all = 0;
          }
        }
      }
    }
    for (int g = 0; g < s->capsules; ++g) {
      const double* pose = poses + 12 * s->capsule_pose[g];
      place(pose, s->capsule_ends + 6 * g, ends + 6 * g);
      place(pose, s->capsule_ends + 6 * g + 3, ends + 6 * g + 3);
    }
    for (int p = 0; p < s->self_pairs; ++p) {
      const double* A = ends + 6 * s->pair_first[p];
      const double* B = ends + 6 * s->pair_second[p];
      double mid[3];
      for (int a = 0; a < 3; ++a) mid[a] = 0.5 * ((A[a] + A[a + 3]) - (B[a] + B[a + 3]));
      if (dot3(mid, mid) > s->pair_sphere2[p]) continue;
      if (segment_distance(A, A + 3, B, B + 3) > s->pair_reach[p]) continue;
      row_open[s->pair_world[p]] = 1;
      all = 0;
    }
    free_[k] = (uint8_t) all;
  }
  return 0;
}

/* segment_distance for n segment pairs ([n][12]: p1 q1 p2 q2), so that a test can hold it to
 * numpy's segment_distances on degenerate and parallel segments. */
void tp_segment_distances(int n, const double* ends, double* out) {
  for (int k = 0; k < n; ++k) {
    const double* e = ends + 12 * (int64_t) k;
    out[k] = segment_distance(e, e + 3, e + 6, e + 9);
  }
}
