"""Output that C++ libraries write to the process's stderr, caught so errors stay one line.

urdfdom (under Pinocchio's URDF parser) prints its diagnosis, "Error: parent link [zz] of joint
[j1] not found ...", straight to file descriptor 2 and then raises a bare "does not contain a
valid URDF model". Catching the descriptor lets the one-line error carry the cause instead.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass


@dataclass
class NativeOutput:
    text: str = ""

    def first_error(self) -> str | None:
        """The first "Error:" message, joined onto one line, without its C++ source location."""
        match = re.search(r"Error:\s*(.+?)(?:\n\s+at line \d+ in \S+|\Z)", self.text, re.S)
        return " ".join(match.group(1).split()) if match else None


@contextlib.contextmanager
def captured_stderr() -> Iterator[NativeOutput]:
    """Redirect file descriptor 2 (C and C++ writes included) into a buffer for the block."""
    out = NativeOutput()
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as buffer:
        os.dup2(buffer.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            buffer.seek(0)
            out.text = buffer.read().decode("utf-8", "replace")
