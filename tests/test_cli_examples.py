"""Every example the command line shows works: each ``rcm-cosim ...`` line of every ``--help`` and of the
README (its fenced ``sh`` blocks and its inline ``rcm-cosim ...`` spans) is run here, from one scratch
folder, shortened with ``--stop-time 0.2`` where it would run a long closed loop. The few that take
minutes or set the machine up are listed in :data:`NOT_RUN` with the reason; the README's synopses
(``rcm-cosim run [SCENARIO] --out DIR``) are checked against the parser instead. Also: every subcommand
has a description and examples, every option a help text, and ``--version`` prints the version.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
from pathlib import Path

import pytest

from rcm_cosim import __version__
from rcm_cosim.cli.helptext import EXAMPLES
from rcm_cosim.cli.main import build_parser, main

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"

#: Examples not run here, with the reason (each is still checked to parse).
NOT_RUN = {
    "python3 -m venv .venv && .venv/bin/pip install -e '.[test]' && .venv/bin/rcm-cosim run --out out/breathing":
        "the README's set-up: creates a venv and installs the package (its run part is the first run example)",
    "rcm-cosim table1 --out out/table1": "about 5 minutes on 2 cores (308 runs: every case and the extras on both plants, 10 seeds); the "
                                         "--stop-time 0.3 --no-extras --seeds 2 example runs the same code",
    "rcm-cosim report --out reports": "about 11 minutes (Table 1 on both plants over 10 seeds, the stability study, the robustness sweep)",
    ".venv/bin/rcm-cosim report --out reports": "about 11 minutes (Table 1 on both plants over 10 seeds, the stability study, the robustness sweep)",
    "rcm-cosim report --out reports/": "about 11 minutes (Table 1 on both plants over 10 seeds, the stability study, the robustness sweep)",
    "rcm-cosim report": "about 11 minutes (Table 1 on both plants over 10 seeds, the stability study, the robustness sweep)",
    "rcm-cosim report --only stability --out reports-stability":
        "several minutes: tuning at 1 ms and 10 ms, both planes, co-simulated cross-checks",
    "rcm-cosim analyse experiment-two-sine --out out/analysis": "a few minutes: tuning and the cross-checks",
    "rcm-cosim analyse experiment-two-sine-10ms --plane xz --no-crosscheck --no-fuzzy-sweep --out out/a10":
        "about 2 minutes: the Q/R tuning at 1 ms and 10 ms",
}

#: Commands whose outputs later examples read (the FMUs, the SSP, a run folder): run first, in this order.
PRODUCERS = ("build-fmus", "export-ssp", "export-fmu", "run")

#: Subcommands whose closed loops are shortened when the example gives no --stop-time.
SHORTENED = ("run", "compare-engines", "table1")


def _subparsers() -> dict:
    parser = build_parser()
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return dict(action.choices)


def help_examples() -> list[str]:
    """Every ``rcm-cosim ...`` line of every subcommand's ``--help`` (comments removed)."""
    lines = []
    for sub in _subparsers().values():
        for line in sub.format_help().splitlines():
            if line.strip().startswith("rcm-cosim "):
                lines.append(line.split("#")[0].strip())
    return lines


def _placeholder(command: str) -> bool:
    """A synopsis, not an example: ``[OPTIONAL]``, ``a|b`` or an upper-case name such as ``DIR``."""
    return bool(re.search(r"[\[|]|\b[A-Z][A-Z_]+\b", command.replace(".fmu", "")))


def readme_commands() -> tuple[list[str], list[str]]:
    """(examples, synopses) of the README: ``rcm-cosim`` lines of its ``sh`` blocks and inline spans."""
    text = README.read_text(encoding="utf-8")
    found = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        found += [line.split("  #")[0].strip() for line in block.splitlines() if "rcm-cosim" in line]
    found += [m.replace("\\|", "|") for m in re.findall(r"`((?:\.venv/bin/)?rcm-cosim [^`]*)`", text)]
    examples = [c for c in dict.fromkeys(found) if c in NOT_RUN or not _placeholder(c)]
    return examples, [c for c in dict.fromkeys(found) if c not in examples]


def _argv(command: str) -> list[str]:
    """The arguments after ``rcm-cosim``, shortened (``--stop-time 0.2``) where the run would be long."""
    words = shlex.split(command, comments=True)
    words = words[words.index(next(w for w in words if w.endswith("rcm-cosim"))) + 1:]
    if words and words[0] in SHORTENED and "--stop-time" not in words:
        words += ["--stop-time", "0.2"]
    return words


def _order(command: str) -> int:
    words = _argv(command)
    return PRODUCERS.index(words[0]) if words and words[0] in PRODUCERS else len(PRODUCERS)


ALL = sorted(dict.fromkeys(help_examples() + readme_commands()[0]), key=_order)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A scratch folder in which every example runs."""
    return tmp_path_factory.mktemp("examples")


def _run(command: str, cwd: Path) -> tuple[int, str]:
    """Exit status and stderr of ``rcm-cosim`` with the example's arguments, run in ``cwd``."""
    err = io.StringIO()
    here = os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(_argv(command))
            except SystemExit as exc:  # argparse: --help, --version, a usage error
                code = exc.code
    finally:
        os.chdir(here)
    return code, err.getvalue()


def _needed(command: str) -> bool:
    """A producer other examples read from: the FMUs, the SSP, the replayed run folder."""
    words = _argv(command)
    return words[0] in ("build-fmus", "export-ssp") or "--replay" in words


@pytest.fixture(scope="module")
def produced(workdir):
    """Exit status and stderr of every needed producer example, run first (in :data:`PRODUCERS` order)."""
    return {c: _run(c, workdir) for c in ALL if c not in NOT_RUN and _order(c) < len(PRODUCERS) and _needed(c)}


@pytest.mark.parametrize("command", ALL)
def test_example_works(command, workdir, produced):
    if command in NOT_RUN:
        pytest.skip(NOT_RUN[command])
    code, err = produced[command] if command in produced else _run(command, workdir)
    assert code == 0, f"{command!r} exited {code}: {err}"


def test_examples_that_are_not_run_are_shown_and_parse():
    parser = build_parser()
    for command in NOT_RUN:
        assert command in ALL, f"NOT_RUN lists {command!r}, which no --help and no README shows"
        if "pip install" not in command:
            parser.parse_args(_argv(command))


def test_readme_synopses_name_real_commands_and_options():
    subs = _subparsers()
    _, synopses = readme_commands()
    assert synopses, "the README's command table should be found"
    for synopsis in synopses:
        words = synopsis.replace("[", " ").replace("]", " ").replace("|", " ").split()
        named = list(subs) if words[1] == "COMMAND" else [words[1]]  # "rcm-cosim COMMAND --help": every one
        for name in named:
            assert name in subs, synopsis
            options = {s for a in subs[name]._actions for s in a.option_strings}
            for w in words[2:]:
                if w.startswith("--"):
                    assert w in options, f"{synopsis}: {name} has no option {w}"


def test_every_subcommand_has_a_description_examples_and_option_help():
    for name, sub in _subparsers().items():
        assert sub.description and len(sub.description) > 40, name
        assert EXAMPLES.get(name), f"{name} shows no example"
        for action in sub._actions:
            assert action.help, f"{name} {action.option_strings or action.dest}: no help text"
        # an option help's "e.g. --x y" is an example too: it must be one of the command's examples
        for fragment in re.findall(r"e\.g\. (--\S+ \S+)", " ".join(sub.format_help().split())):
            assert any(fragment in e for e in EXAMPLES[name]), f"{name}: 'e.g. {fragment}' is not among its examples"


def test_help_shows_every_example_whole():
    """The formatter keeps the example lines as written (a wrapped one would not run)."""
    assert sorted(help_examples()) == sorted(e.split("#")[0].strip() for v in EXAMPLES.values() for e in v)


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"rcm-cosim {__version__}"
