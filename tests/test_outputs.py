"""All-or-nothing output folders: one run's set or the previous one, foreign folders refused."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tendonplan.cli import main
from tendonplan.outputs import MANIFEST, OutputError, OutputSet, output_set, read_manifest


def _write_set(path: Path, text: str, fail: bool = False) -> None:
    with output_set(path, "demo-kind", "subject", ("a.txt", "b.txt")) as out:
        (out.staging / "a.txt").write_text(text)
        if fail:
            raise RuntimeError("stopped between the two files")
        (out.staging / "b.txt").write_text(text)


def test_a_failed_run_leaves_the_previous_set_whole(tmp_path: Path) -> None:
    target = tmp_path / "res"
    _write_set(target, "one")
    with pytest.raises(RuntimeError):
        _write_set(target, "two", fail=True)
    assert (target / "a.txt").read_text() == (target / "b.txt").read_text() == "one"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # no staging left behind
    _write_set(target, "three")
    assert (target / "a.txt").read_text() == (target / "b.txt").read_text() == "three"
    assert read_manifest(target) == {"kind": "demo-kind", "subject": "subject",
                                     "files": ["a.txt", "b.txt"]}


def test_a_failed_first_run_leaves_no_folder(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        _write_set(tmp_path / "new" / "deeper" / "res", "x", fail=True)
    assert list(tmp_path.iterdir()) == []  # the parents it made are gone too


def test_files_of_the_old_set_not_in_the_new_one_go(tmp_path: Path) -> None:
    with output_set(tmp_path / "r", "k", "s", ("*.txt",)) as out:
        (out.staging / "old.txt").write_text("x")
    with output_set(tmp_path / "r", "k", "s", ("*.txt",)) as out:
        (out.staging / "new.txt").write_text("y")
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == [MANIFEST, "new.txt"]


@pytest.mark.parametrize(("existing", "message"), [
    ({"notes.docx": "mine"}, "holds files that are not a k result (notes.docx)"),
    ({MANIFEST: json.dumps({"kind": "scene", "subject": "rect"})},
     "holds a scene result of 'rect', not a k result of 's'"),
    ({MANIFEST: json.dumps({"kind": "k", "subject": "shield"})},
     "holds a k result of 'shield', not a k result of 's'"),
])
def test_a_folder_holding_something_else_is_refused_untouched(tmp_path: Path, existing: dict[str, str],
                                                             message: str) -> None:
    target = tmp_path / "r"
    target.mkdir()
    for name, text in existing.items():
        (target / name).write_text(text)
    with pytest.raises(OutputError, match=re.escape(message)), output_set(target, "k", "s", ("*.txt",)):
        pytest.fail("the body must not run")
    assert {p.name: p.read_text() for p in target.iterdir()} == existing
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_a_folder_of_our_names_without_manifest_is_ours(tmp_path: Path) -> None:
    target = tmp_path / "r"
    target.mkdir()
    (target / "a.txt").write_text("from before manifests")
    _write_set(target, "new")
    assert (target / "a.txt").read_text() == "new"


def test_a_file_as_output_folder_is_refused(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        OutputSet(blocker, "k", "s").prepare()


def test_an_interrupted_swap_is_recovered(tmp_path: Path) -> None:
    """On a file system without an atomic exchange the swap is two renames; a kill between them
    leaves the old set under `.NAME.old`, which the next run puts back before anything else."""
    target = tmp_path / "res"
    _write_set(target, "one")
    os.rename(target, tmp_path / ".res.old")  # as a kill after the first rename leaves it
    out = OutputSet(target, "demo-kind", "subject", ("a.txt", "b.txt"))
    out.prepare()
    assert (target / "a.txt").read_text() == "one"
    out.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]


def test_cli_outputs_refuse_a_file_and_a_foreign_folder(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["urdf", "-o", str(blocker)]) == 2
    assert capsys.readouterr().err.strip() == f"tendonplan: error: -o {blocker}: is a file, not a folder"
    scene = tmp_path / "scene"
    assert main(["scene", "build", "rect", "--length", "4", "-o", str(scene)]) == 0
    assert main(["urdf", "-o", str(scene)]) == 2  # a scene folder is not a URDF folder
    assert "holds a scene result of 'rect', not a urdf result" in capsys.readouterr().err
    assert main(["scene", "build", "shield", "--length", "4", "-o", str(scene)]) == 2
    assert "holds a scene result of 'rect', not a scene result of 'shield'" in capsys.readouterr().err
    assert read_manifest(scene)["subject"] == "rect"


def test_a_failed_scene_build_over_a_scene_leaves_it_loading(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    from tendonplan.scene import load_scene

    scene = tmp_path / "scene"
    assert main(["scene", "build", "rect", "--length", "4", "-o", str(scene)]) == 0
    before = {p.name: p.read_bytes() for p in scene.iterdir()}
    bad = tmp_path / "bad.toml"
    bad.write_text("length_m = 5.0\n[rack]\nbracket_depth_m = 0.3\n")  # too short for its cables
    assert main(["scene", "build", "rect", "--params", str(bad), "-o", str(scene)]) == 2
    capsys.readouterr()
    assert {p.name: p.read_bytes() for p in scene.iterdir()} == before
    assert load_scene(scene / "scene.toml").corridor.length_m == pytest.approx(4.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "scene"]


def test_workspace_killed_mid_run_keeps_old_outputs_and_resumes(tmp_path: Path) -> None:
    """A workspace run over an existing result, killed mid-way, leaves the old set whole and its
    finished chunks in the staging folder; the rerun resumes and then removes the chunks."""
    out = tmp_path / "ws"
    args = [sys.executable, "-m", "tendonplan", "analyze", "workspace", "--workers", "1",
            "--no-plots", "--json", "-o", str(out)]
    subprocess.run([*args, "--samples", "2000"], check=True, capture_output=True, timeout=120)
    old = {p.name: p.read_bytes() for p in out.iterdir()}
    staging = tmp_path / ".ws.partial" / ".workspace_chunks"
    proc = subprocess.Popen([*args, "--samples", "400000"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and len(list(staging.glob("chunk_*"))) < 2:
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    done = len(list(staging.glob("chunk_*")))
    assert done >= 2
    assert {p.name: p.read_bytes() for p in out.iterdir()} == old  # the old set, untouched
    result = subprocess.run([*args, "--samples", "400000"], check=True, capture_output=True,
                            timeout=300, text=True)
    assert json.loads(result.stdout)["samples"] == 400000
    assert not (tmp_path / ".ws.partial").exists()  # the chunks go once the results are in place
    assert read_manifest(out)["files"] == ["workspace.json", "workspace_samples.npz"]
