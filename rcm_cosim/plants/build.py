"""Build FMUs from their C sources: the one build entry point, with a content-hash cache.

The plant FMUs (:data:`FMU_NAMES`: LWR4plus, LWR4plusElastic, OrganMotion, AbdominalWall) live in ``rcm_cosim/plants/sources/<Name>/``
(package data), the small test models in ``tests/fmus/<Name>/``; :func:`build_fmu` builds any such model
folder. A folder holds the model's equations (C, written against ``sources/common/model.h``), its variable
table ``variables.json`` and its ``description.json``. The jobs are split by module:

- :mod:`rcm_cosim.plants.spec` reads and validates the two json files into a ``ModelSpec``;
- :mod:`rcm_cosim.plants.cgen` generates the C variable tables (``model_vars.h``/``.c``);
- :mod:`rcm_cosim.plants.description` writes both model descriptions (FMI 2.0 and 3.0);
- :mod:`rcm_cosim.plants.compiler` drives the C compiler and zips the archive;
- this module assembles an FMU's files, hashes them and builds or reuses the FMU.

The FMI plumbing is written once in ``sources/common/instance.c`` (state machine, checked get/set,
doStep, Model Exchange calls, events, FMU states, logging); ``fmi2.c`` and ``fmi3.c`` are thin adapters
that map one FMI version's signatures, types, status codes and callbacks onto it (:data:`SHARED_FILES`).
The LWR4plus parameters (``lwr4plus_params.h/.c``) and its default start values come from
:mod:`rcm_cosim.model.lwr4plus`.

Every FMU is one archive with Co-Simulation and Model Exchange. The plants are built for FMI 2.0 into
the output folder (:func:`default_out_dir`, git-ignored ``build/fmus`` in a checkout) and for FMI 3.0
into its sub-folder ``fmi3/`` (the archive keeps the name of its model identifier). A content hash of
every input (sources, generated files, model description, flags, FMI headers) is stored inside each FMU;
an FMU is rebuilt only when it is missing or its hash differs, so a fresh clone or a changed source always
gets a matching binary.

Public API
----------
FMU_NAMES, FMI_VERSIONS, SHARED_FILES, FmuBuildError, build_fmu, build_fmus, ensure_fmus, ensure_fmus3,
fmu_path, default_out_dir, fmu_dir, source_dir, load_spec, generate_sources (and, re-exported from the
modules above, model_description_xml, model_description_xml3, build_description_xml, value_references3).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
from pathlib import Path
from typing import Any

from rcm_cosim.model import lwr4plus
from rcm_cosim.plants.cgen import model_vars
from rcm_cosim.plants.compiler import (CFLAGS, FMI_HEADERS, NO_COMPILER_MESSAGE, FmuPlan, compile_fmu,
                                       fmi_header_dir, stamp_of)
from rcm_cosim.plants.compiler import binary_platform as _platform
from rcm_cosim.plants.description import (EVENT_INDICATOR_NAME, GUID_TOKEN, build_description_xml,
                                          model_description_xml, model_description_xml3, value_references3)
from rcm_cosim.plants.spec import FmuBuildError, ModelSpec, load_spec_folder

try:
    import fcntl  # POSIX only: serialises builds across processes
except ImportError:
    fcntl = None

__all__ = ["FMU_NAMES", "FMI_VERSIONS", "SHARED_FILES", "FmuBuildError", "build_fmu", "build_fmus", "ensure_fmus",
           "ensure_fmus3", "fmu_path", "default_out_dir", "fmu_dir", "source_dir", "load_spec", "generate_sources",
           "model_description_xml", "model_description_xml3", "build_description_xml", "value_references3",
           "CFLAGS", "FMI_HEADERS", "NO_COMPILER_MESSAGE", "EVENT_INDICATOR_NAME"]

FMU_NAMES = ("LWR4plus", "LWR4plusElastic", "OrganMotion", "AbdominalWall")

#: FMI versions the plants are built for.
FMI_VERSIONS = ("2.0", "3.0")

#: Files of sources/common shared by both FMI versions: the model interface and its services
#: (model.h, model_common.c) and the version-neutral FMI instance logic (instance.h, instance.c).
SHARED_FILES = ("model.h", "model_common.c", "instance.h", "instance.c")

#: Files of sources/common compiled into every FMI 2.0 FMU: the shared files and the FMI 2.0 adapter.
COMMON_FILES = SHARED_FILES + ("fmi2.c",)

#: Files of sources/common compiled into every FMI 3.0 FMU: the shared files and the FMI 3.0 adapter.
COMMON_FILES_FMI3 = SHARED_FILES + ("fmi3.c",)

#: Sub-folder of the output folder holding the FMI 3.0 FMUs.
FMI3_SUBDIR = "fmi3"

#: Bumped when the generator's output format changes (part of the content hash).
BUILD_FORMAT = 1

#: Environment variable that overrides the output folder.
ENV_OUT_DIR = "RCM_COSIM_FMU_DIR"

_stamp_of = stamp_of


def source_dir() -> Path:
    """Folder holding ``common/`` and one folder per plant (package data of ``rcm_cosim.plants``)."""
    root = Path(__file__).resolve().parent / "sources"
    if not (root / "common" / "fmi2.c").is_file():
        raise FmuBuildError(f"the FMU C sources are missing from this installation (looked in {root})")
    return root


def _checkout_root() -> Path | None:
    """The repository root when running from a source checkout, else None."""
    root = Path(__file__).resolve().parents[2]
    if (root / "pyproject.toml").is_file() and (root / "rcm_cosim" / "plants" / "sources").is_dir():
        return root
    return None


def _named_values() -> dict[str, Any]:
    """Named start values a variable table may refer to by string (the LWR4+ parameter table)."""
    return lwr4plus.named_values()


def _generators() -> dict[str, Any]:
    """Generators of extra C files a plant may ask for in description.json ("generated")."""
    return {"lwr4plus": lwr4plus.c_sources}


def load_spec(name: str | os.PathLike) -> ModelSpec:
    """Read and validate one model's description.json and variables.json.

    Parameters
    ----------
    name : str or path
        A plant folder name, one of :data:`FMU_NAMES`, or the path of any model folder (a test model
        in ``tests/fmus/<Name>/``).

    Raises
    ------
    FmuBuildError
        Naming the file, variable and field that is wrong.
    """
    folder = source_dir() / name if isinstance(name, str) and name in FMU_NAMES else Path(name)
    if not folder.is_dir():
        raise FmuBuildError(f"{folder}: no such model folder (plants: {', '.join(FMU_NAMES)})")
    return load_spec_folder(folder, _named_values, _generators())


# ----------------------------------------------------------------------------- assembling and hashing


def generate_sources(spec: ModelSpec, guid: str = GUID_TOKEN, fmi_version: str = "2.0") -> dict[str, str]:
    """All C files of one FMU's sources/ folder: common plumbing, the plant's own, generated ones.

    ``fmi_version`` selects the wrapper (``fmi2.c`` or ``fmi3.c``); the model files are the same.
    """
    files: dict[str, str] = {}
    root = source_dir()
    for name in (COMMON_FILES_FMI3 if fmi_version == "3.0" else COMMON_FILES):
        files[name] = (root / "common" / name).read_text(encoding="utf-8")
    for name in spec.sources:  # a source may live in another plant's folder ("../LWR4plus/dynamics.c")
        files[Path(name).name] = (spec.folder / name).read_text(encoding="utf-8")
    gens = _generators()
    for g in spec.generated:
        for name, text in gens[g]().items():
            files[name] = text
    files.update(model_vars(spec, guid))
    return files


def _check_version(fmi_version: str) -> str:
    if fmi_version not in FMI_VERSIONS:
        raise FmuBuildError(f"unknown FMI version {fmi_version!r} (known: {', '.join(FMI_VERSIONS)})")
    return fmi_version


def _digest(files: dict[str, str], md: str, fmi_version: str) -> str:
    """SHA-256 of everything an FMU is built from: format, flags, files, model description, headers."""
    h = hashlib.sha256()
    # the FMI 2.0 hash input is unchanged from before FMI 3.0 existed (no needless rebuilds)
    fmi_line = "" if fmi_version == "2.0" else f"fmi {fmi_version}\n"
    h.update(f"format {BUILD_FORMAT}\n{fmi_line}flags {' '.join(CFLAGS)}\n".encode())
    for fname in sorted(files):
        h.update(f"file {fname}\n".encode() + files[fname].encode() + b"\0")
    h.update(md.encode())
    hdr = fmi_header_dir(fmi_version)
    for hname in FMI_HEADERS[fmi_version]:
        h.update((hdr / hname).read_bytes())
    return h.hexdigest()


def _plan(name: str | os.PathLike, fmi_version: str = "2.0") -> FmuPlan:
    """The files, model description and content hash of one FMU (a plant name or a model folder)."""
    spec = load_spec(name)
    files = generate_sources(spec, fmi_version=fmi_version)
    c_files = tuple(sorted(f for f in files if f.endswith(".c")))
    if fmi_version == "3.0":
        md = model_description_xml3(spec, GUID_TOKEN)
        files["buildDescription.xml"] = build_description_xml(spec, c_files)
    else:
        md = model_description_xml(spec, GUID_TOKEN, c_files)
    digest = _digest(files, md, fmi_version)
    hx = digest[:32]
    guid = "{" + f"{hx[:8]}-{hx[8:12]}-{hx[12:16]}-{hx[16:20]}-{hx[20:32]}" + "}"
    files = {k: v.replace(GUID_TOKEN, guid) for k, v in files.items()}
    return FmuPlan(spec, files, md.replace(GUID_TOKEN, guid), digest, guid, fmi_version, BUILD_FORMAT)


def _build(plan: FmuPlan, out: Path, force: bool) -> Path:
    """Compile the plan into ``out`` unless an FMU with its hash is already there."""
    target = out / f"{plan.spec.name}.fmu"
    with _lock(out):
        if force or stamp_of(target) != plan.digest:
            compile_fmu(plan, out)
    return target


def fmu_dir(out_dir: str | os.PathLike | None = None, fmi_version: str = "2.0") -> Path:
    """Folder of the FMUs of one FMI version: the output folder (2.0) or its ``fmi3/`` (3.0)."""
    out = Path(out_dir) if out_dir is not None else default_out_dir()
    return out / FMI3_SUBDIR if _check_version(fmi_version) == "3.0" else out


def default_out_dir() -> Path:
    """Where the FMUs are built.

    ``$RCM_COSIM_FMU_DIR`` if set; else ``<repo>/build/fmus`` in a source checkout (git-ignored);
    else a user cache folder (``$XDG_CACHE_HOME/rcm-cosim/fmus``, default ``~/.cache/rcm-cosim/fmus``).
    """
    env = os.environ.get(ENV_OUT_DIR)
    if env:
        return Path(env).expanduser()
    root = _checkout_root()
    if root is not None:
        return root / "build" / "fmus"
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "rcm-cosim" / "fmus"


@contextlib.contextmanager
def _lock(out_dir: Path):
    """Serialise builds into one folder across processes (pytest-xdist workers)."""
    if fcntl is None:  # not POSIX: rely on the atomic rename alone
        yield
        return
    with open(out_dir / ".build.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def build_fmus(out_dir: str | os.PathLike | None = None, force: bool = False,
               names: tuple[str, ...] = FMU_NAMES, fmi_version: str = "2.0") -> dict[str, Path]:
    """Build the plant FMUs of one FMI version.

    Parameters
    ----------
    out_dir : path, optional
        Output folder (default :func:`default_out_dir`); created if missing. FMI 3.0 FMUs go to
        its sub-folder ``fmi3/`` (:func:`fmu_dir`).
    force : bool
        Rebuild even the FMUs whose content hash matches.
    names : tuple of str
        Which FMUs (default all of :data:`FMU_NAMES`).
    fmi_version : {"2.0", "3.0"}
        FMI version to build (both from the same model sources).

    Returns
    -------
    dict
        FMU name -> path of the ``.fmu`` file.

    Raises
    ------
    FmuBuildError
        Bad variable table, unknown FMI version, missing compiler (with what to install) or compile
        error.
    """
    out = fmu_dir(out_dir, fmi_version)
    out.mkdir(parents=True, exist_ok=True)
    result = {}
    for name in names:
        if name not in FMU_NAMES:
            raise FmuBuildError(f"unknown FMU {name!r} (known: {FMU_NAMES})")
        result[name] = _build(_plan(name, fmi_version), out, force)
    return result


def build_fmu(model_dir: str | os.PathLike, out_dir: str | os.PathLike, fmi_version: str = "2.0",
              force: bool = False) -> Path:
    """Build the FMU of any model folder (plant or test model) into ``out_dir/<Name>.fmu``.

    The folder holds ``description.json``, ``variables.json`` and the C sources they name, written
    against ``sources/common/model.h``; the common plumbing is compiled in. As for the plants, the FMU
    is rebuilt only when its content hash changed (unless ``force``).

    Parameters
    ----------
    model_dir : path
        The model folder (its name is the model name).
    out_dir : path
        Output folder, created if missing (no ``fmi3/`` sub-folder: the caller chooses).
    fmi_version : {"2.0", "3.0"}
    force : bool
        Rebuild even when the content hash matches.

    Returns
    -------
    Path
        The ``.fmu`` file.

    Raises
    ------
    FmuBuildError
        Bad model folder, unknown FMI version, missing compiler or compile error.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return _build(_plan(Path(model_dir), _check_version(fmi_version)), out, force)


_checked: dict[tuple[str, str, str], Path] = {}


def _ensure(out_dir: str | os.PathLike | None, fmi_version: str) -> dict[str, Path]:
    out = str(Path(out_dir) if out_dir is not None else default_out_dir())
    missing = [n for n in FMU_NAMES
               if (out, fmi_version, n) not in _checked or not _checked[(out, fmi_version, n)].is_file()]
    if missing:
        for name, path in build_fmus(out, names=tuple(missing), fmi_version=fmi_version).items():
            _checked[(out, fmi_version, name)] = path
    return {n: _checked[(out, fmi_version, n)] for n in FMU_NAMES}


def ensure_fmus(out_dir: str | os.PathLike | None = None) -> dict[str, Path]:
    """Paths of up-to-date FMI 2.0 FMUs, building any that is missing or stale (content hash), once per process."""
    return _ensure(out_dir, "2.0")


def ensure_fmus3(out_dir: str | os.PathLike | None = None) -> dict[str, Path]:
    """Paths of up-to-date FMI 3.0 FMUs (``<out>/fmi3/<name>.fmu``), building them as :func:`ensure_fmus` does."""
    return _ensure(out_dir, "3.0")


def fmu_path(name: str, out_dir: str | os.PathLike | None = None, fmi_version: str = "2.0") -> Path:
    """Path of one up-to-date plant FMU (a name of :data:`FMU_NAMES`), building it if needed."""
    if name not in FMU_NAMES:
        raise FmuBuildError(f"unknown FMU {name!r} (known: {FMU_NAMES})")
    return _ensure(out_dir, _check_version(fmi_version))[name]


if __name__ == "__main__":  # python -m rcm_cosim.plants.build [--force]: the plants, both FMI versions
    for version in FMI_VERSIONS:
        for n, p in build_fmus(force="--force" in sys.argv[1:], fmi_version=version).items():
            print(f"{n} (FMI {version}): {p}")
