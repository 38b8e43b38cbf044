"""Build the controller core's shared library, once, cached by the content hash of its inputs.

The library is compiled from ``rcm_cosim/native/sources/ctrl.{c,h}``, the plants' LWR4+ kinematics and
dynamics (``rcm_cosim/plants/sources/LWR4plus/dynamics.{c,h}``) and the generated parameter table
(``lwr4plus_params.{c,h}``, :func:`rcm_cosim.model.lwr4plus.c_sources`), with the compiler and flags of the
plants (:mod:`rcm_cosim.plants.compiler`). The file name carries the SHA-256 of every input and of the
flags: ``<fmu dir>/native/librcm_ctrl-<hash>.so``. A missing library is compiled (into a temporary file,
renamed atomically) and its build time printed once, on standard error; an existing one is reused.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tempfile
import time
from functools import lru_cache
from pathlib import Path

from rcm_cosim.model import lwr4plus
from rcm_cosim.plants import build as plants_build
from rcm_cosim.plants.compiler import CFLAGS, NO_COMPILER_MESSAGE, binary_platform, compiler
from rcm_cosim.plants.spec import FmuBuildError

NAME = "librcm_ctrl"

#: The core's own C files (package data of rcm_cosim.native).
OWN_FILES = ("ctrl.c", "ctrl.h")

#: The plants' files it reuses (kinematics, dynamics), from the LWR4plus folder.
PLANT_FILES = ("dynamics.c", "dynamics.h")


def source_files() -> dict[str, str]:
    """File name -> text of every C file the library is built from."""
    own = Path(__file__).resolve().parent / "sources"
    files = {name: (own / name).read_text(encoding="utf-8") for name in OWN_FILES}
    plant = plants_build.source_dir() / "LWR4plus"
    files.update({name: (plant / name).read_text(encoding="utf-8") for name in PLANT_FILES})
    files.update(lwr4plus.c_sources())
    return files


def digest(files: dict[str, str]) -> str:
    """SHA-256 (hex) of the flags and every file."""
    h = hashlib.sha256(f"flags {' '.join(CFLAGS)}\n".encode())
    for name in sorted(files):
        h.update(f"file {name}\n".encode() + files[name].encode() + b"\0")
    return h.hexdigest()


def out_dir() -> Path:
    """Folder of the compiled cores: ``native/`` in the plants' FMU folder (git-ignored in a checkout)."""
    return plants_build.default_out_dir() / "native"


@lru_cache(maxsize=None)
def library_path() -> Path:
    """Path of the up-to-date shared library, compiling it if missing (its build time printed)."""
    files = source_files()
    _, ext = binary_platform()
    out = out_dir()
    target = out / f"{NAME}-{digest(files)[:16]}{ext}"
    if target.is_file():
        return target
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with plants_build._lock(out):  # the plants' cross-process lock: one build per folder at a time
        if not target.is_file():
            _compile(files, target)
            print(f"rcm-cosim: compiled the controller core {target.name} in {time.perf_counter() - t0:.2f} s "
                  f"(cached in {out})", file=sys.stderr)
    return target


def _compile(files: dict[str, str], target: Path) -> None:
    cc = compiler()
    with tempfile.TemporaryDirectory(prefix=".ctrl-", dir=target.parent) as tmp:
        for name, text in files.items():
            Path(tmp, name).write_text(text, encoding="utf-8")
        c_files = sorted(f for f in files if f.endswith(".c"))
        cmd = [*cc, *CFLAGS, "-I.", *c_files, "-o", "lib.so", "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp)
        except OSError as exc:
            raise FmuBuildError(f"cannot run the C compiler {cc[0]!r}: {exc}. {NO_COMPILER_MESSAGE}") from None
        if proc.returncode != 0:
            raise FmuBuildError(f"compiling the controller core failed ({' '.join(cmd)}):\n"
                                f"{proc.stderr.strip() or proc.stdout.strip()}")
        os.replace(Path(tmp, "lib.so"), target)  # atomic: a reader sees no library or the whole one
