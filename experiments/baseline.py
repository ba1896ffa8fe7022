"""Another revision's Python module, imported beside this one, for the side-by-side benchmarks
(``experiments.bench_projection``, ``experiments.bench_sweep``)."""
from __future__ import annotations

import importlib.util
import os
import subprocess
import tempfile
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]


def module_at(rev: str, path: str, name: str) -> ModuleType:
    """The file ``path`` (relative to the repository) as it is at revision ``rev``, imported
    as module ``name``. Its own imports resolve to this checkout's packages."""
    src = subprocess.check_output(["git", "show", f"{rev}:{path}"], cwd=REPO, text=True)
    fd, tmp = tempfile.mkstemp(suffix=".py")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(src)
        spec = importlib.util.spec_from_file_location(name, tmp)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        os.unlink(tmp)
    return mod
