"""`rcm-cosim report`: run the studies and write a Markdown report per study plus an index.

A study is a module with a function ``run_study(out_dir) -> list of files`` (the first Markdown file it
returns is the study's report) and optionally a ``TITLE``; a ``run_study`` that also takes
``on_progress`` is told how far it is (:data:`rcm_cosim.app.progress.ProgressFn`), and the report shows
a progress bar per study. The packaged studies are the modules named in
:data:`PACKAGED` (``rcm_cosim.studies.table1``, ``rcm_cosim.studies.stability``,
``rcm_cosim.studies.robustness``); a folder of a user's own
study files can be passed instead. Each runs into ``<out>/<study>/``; the index lists every study with its
files, figures inline, the package version and the parameters (every packaged scenario, fully resolved).
HTML copies are written next to the Markdown.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import json
import time
from pathlib import Path

from rcm_cosim import __version__
from rcm_cosim.app.progress import ProgressBar
from rcm_cosim.scenario import load, packaged


#: The packaged studies, in the order the report runs them (modules of this package).
PACKAGED = ("table1", "stability", "robustness")


def discover(studies_dir=None) -> dict[str, object]:
    """Study modules by name: the packaged ones, or the ``*.py`` files of ``studies_dir`` (sorted)."""
    if studies_dir is None:
        return {name: importlib.import_module(f"rcm_cosim.studies.{name}") for name in PACKAGED}
    folder = Path(studies_dir)
    if not folder.is_dir():
        raise FileNotFoundError(f"studies folder not found: {folder}")
    return {p.stem: _load(p.stem, p) for p in sorted(folder.glob("*.py")) if not p.name.startswith("_")}


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(f"rcm_cosim_study_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "run_study"):
        raise AttributeError(f"{path}: a study needs a function run_study(out_dir)")
    return module


def parameters_markdown() -> str:
    lines = ["# Parameters of every packaged scenario", "",
             f"rcm-cosim {__version__}. Each scenario fully resolved (defaults filled in); the files are in "
             "`rcm_cosim/scenario/packaged/`.", ""]
    for name in sorted(packaged()):
        s = load(name)
        lines += [f"## {name}", "", s.description, "", "```json", json.dumps(s.config, indent=2), "```", ""]
    return "\n".join(lines)


def _html(md_path: Path) -> None:
    try:
        import markdown  # optional at run time: without it the report has no HTML copies
    except ImportError:
        return
    body = markdown.markdown(md_path.read_text(), extensions=["tables", "fenced_code"])
    md_path.with_suffix(".html").write_text(f"<!doctype html><meta charset='utf-8'><title>{md_path.stem}</title>"
                                            f"<body style='font-family:sans-serif;max-width:60em'>{body}</body>")


def _run_study(name: str, module, out: Path, quiet: bool) -> list:
    """The files of one study, run under a progress bar (when it reports progress; else a bar of 1)."""
    takes_progress = "on_progress" in inspect.signature(module.run_study).parameters
    with ProgressBar(name, quiet=quiet, unit="stage") as bar:
        if takes_progress:
            return [Path(f) for f in module.run_study(out / name, on_progress=bar)]
        bar(name, 0, 1)
        files = [Path(f) for f in module.run_study(out / name)]
        bar("done", 1, 1)
        return files


def run_report(out_dir, studies_dir=None, only=None, quiet: bool = True) -> Path:
    """Run the studies (all, or those named in `only`) and write the index; returns the index path.

    ``studies_dir``: a folder of the user's own study files instead of the packaged studies.
    ``quiet``: no progress bars (else one per study on stderr, when it is a terminal).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    studies = discover(studies_dir)
    if only:
        unknown = set(only) - set(studies)
        if unknown:
            raise ValueError(f"unknown studies {sorted(unknown)}; known: {sorted(studies)}")
        studies = {k: v for k, v in studies.items() if k in only}
    (out / "parameters.md").write_text(parameters_markdown())
    lines = ["# rcm-cosim reports", "", f"Package version {__version__}; generated "
             f"{time.strftime('%Y-%m-%d %H:%M:%S')} by `rcm-cosim report`.", "",
             "- [Parameters of every packaged scenario](parameters.md)", ""]
    for name, module in studies.items():
        t0 = time.perf_counter()
        files = _run_study(name, module, out, quiet)
        wall = time.perf_counter() - t0
        title = getattr(module, "TITLE", (module.__doc__ or name).strip().splitlines()[0])
        main = next((f for f in files if f.suffix == ".md"), None)
        lines += [f"## {title}", "", f"Study `{module.__name__}`, {wall:.0f} s.", ""]
        if main is not None:
            lines.append(f"- report: [{main.relative_to(out)}]({main.relative_to(out)})")
        for f in files:
            if f.suffix == ".md":
                _html(f)
            if f.suffix == ".png":
                lines.append(f"\n![{f.name}]({f.relative_to(out)})")
            elif f != main:
                lines.append(f"- [{f.relative_to(out)}]({f.relative_to(out)})")
        lines.append("")
    index = out / "index.md"
    index.write_text("\n".join(lines))
    _html(index)
    _html(out / "parameters.md")
    return index
