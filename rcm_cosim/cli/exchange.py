"""``rcm-cosim export-fmu``, ``export-ssp`` and ``compare-engines``: register them with
:func:`add_exchange_parsers` on the main parser's subparsers.

``run`` with an ``.ssp`` argument is the main CLI's: it calls :func:`rcm_cosim.exchange.ssp.run_ssp`.
"""

from __future__ import annotations

import argparse

from rcm_cosim.app.progress import ProgressBar
from rcm_cosim.cli.common import EXIT_OK
from rcm_cosim.cli.helptext import subparser_kwargs
from rcm_cosim.exchange.controller_fmu import KINDS, export_controller_fmu
from rcm_cosim.exchange.native_fmu import export_native_controller_fmu
from rcm_cosim.exchange.engines import ENGINES, EngineError, compare, run
from rcm_cosim.exchange.ssp import check_ssp, export_ssp, scenario_of


def cmd_export_fmu(args: argparse.Namespace) -> int:
    """Write the controller as native FMI 2.0 and 3.0 Co-Simulation FMUs (or, with --python-controller,
    the block as a PythonFMU FMU)."""
    if args.python_controller:
        path = export_controller_fmu(args.controller, args.out, args.scenario)
        print(f"{path}  (FMI 2.0 Co-Simulation, PythonFMU; needs a host Python with rcm_cosim installed: "
              "pip install rcm-cosim[exchange])")
        return EXIT_OK
    for version, path in export_native_controller_fmu(args.controller, args.out, args.scenario).items():
        print(f"{path}  (FMI {version} Co-Simulation, native: no Python needed by the host)")
    return EXIT_OK


def cmd_export_ssp(args: argparse.Namespace) -> int:
    """Write a scenario's closed loop as an SSP 1.0 archive."""
    path = export_ssp(args.scenario, args.out, stop_time=args.stop_time, python_controller=args.python_controller)
    desc = check_ssp(path)
    e = desc.experiment
    print(f"{path}: {len(desc.components)} components ({', '.join(c.name for c in desc.components)}), "
          f"{len(desc.connections)} connections, t = {e.start_time:g}..{e.stop_time:g} s, step {e.step:g} s; "
          "valid against the SSP 1.0 schemas")
    return EXIT_OK


def cmd_compare_engines(args: argparse.Namespace) -> int:
    """Run one SSP in our master, libcosim and FMPy and print how they agree."""
    found = scenario_of(args.ssp)
    if found is None:
        raise EngineError(f"{args.ssp} carries no scenario (resources/scenario.json): metrics unknown")
    sc, _ = found
    engines = list(args.engines or ENGINES)
    traces = []
    with ProgressBar("compare-engines", quiet=args.quiet, unit="engine") as bar:
        for i, engine in enumerate(engines):
            bar(engine, i, len(engines))
            traces.append(run(engine, args.ssp, stop_time=args.stop_time))
        bar("done", len(engines), len(engines))
    for a in compare(traces, sc):
        print(f"{a.engine:>9} vs {a.reference}: max |d p_tip| {a.max_tip_m:.3e} m, worst {a.max_signal[0]} "
              f"{a.max_signal[1]:.3e}; RMSE traj {a.rmse_traj_mm:.3f} mm, RMSE rcm {a.rmse_rcm_mm:.3f} mm"
              f"{'' if a.same_printed else '  (metrics differ as printed)'}")
    return EXIT_OK


def add_exchange_parsers(subparsers) -> None:
    """Add ``export-fmu``, ``export-ssp`` and ``compare-engines`` to the main parser's subparsers."""
    p = subparsers.add_parser("export-fmu", **subparser_kwargs(
        "export-fmu", "write the controller as native FMI 2.0 and 3.0 Co-Simulation FMUs",
        "Write a controller (MPC with fuzzy, MPC, decoupled) as native FMI 2.0 (<out>/<Model>.fmu) and FMI 3.0 "
        "(<out>/fmi3/<Model>.fmu) Co-Simulation FMUs compiled from C (a C compiler is needed; the build is "
        "cached): the compiled controller core with the scenario's values frozen in (MPC gains, path, fuzzy "
        "sets); no Python needed by the host. The MPC weights are fixed at export; delay, q_start, the fuzzy "
        "gains, ik.* and decoupled.* are tunable at initialisation. --python-controller writes the block as a "
        "PythonFMU FMU instead (FMI 2.0; the host needs a Python with rcm-cosim[exchange])."))
    p.add_argument("--controller", choices=KINDS, required=True, help="controller block to export")
    p.add_argument("--out", required=True, help="output folder (the file is <out>/<ModelName>.fmu)")
    p.add_argument("--scenario", default=None,
                   help="scenario embedded as the FMU's default (name or TOML path; default experiment-two-sine, "
                        "experiment-one-sine for decoupled)")
    p.add_argument("--python-controller", action="store_true",
                   help="write the PythonFMU controller (the Python block; needs a host Python) instead")
    p.set_defaults(func=cmd_export_fmu)

    p = subparsers.add_parser("export-ssp", **subparser_kwargs(
        "export-ssp", "write a scenario's closed loop as an SSP 1.0 archive",
        "Write a scenario's closed loop (the plant FMUs, the controller FMU, their connections and parameters, "
        "the default experiment) as an SSP 1.0 archive, checked against the SSP 1.0 schemas; "
        "'rcm-cosim run system.ssp' runs it, 'rcm-cosim compare-engines system.ssp' runs it in three engines."))
    p.add_argument("scenario", nargs="?", default="breathing",
                   help="packaged scenario name or TOML path (default: breathing)")
    p.add_argument("--out", required=True, help="the .ssp file to write")
    p.add_argument("--stop-time", type=float, default=None, help="stop time of the default experiment (s)")
    p.add_argument("--python-controller", action="store_true",
                   help="use the PythonFMU controller FMU (needs a host Python) instead of the native one")
    p.set_defaults(func=cmd_export_ssp)

    p = subparsers.add_parser("compare-engines", **subparser_kwargs(
        "compare-engines", "run an SSP in our master, libcosim and FMPy and compare",
        "Run one SSP archive (written by export-ssp) in our master, in libcosim and in FMPy, and print how "
        "far apart their tip positions are and the tip and RCM errors each gives."))
    p.add_argument("ssp", help="an .ssp file written by export-ssp")
    p.add_argument("--stop-time", type=float, default=None,
                   help="stop time (s) (default: the SSP's default experiment)")
    p.add_argument("--engines", nargs="+", choices=("master", "libcosim", "fmpy"), default=None,
                   help="the engines to run (default: all three; the first is the reference)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (there is none when stderr is not a terminal)")
    p.set_defaults(func=cmd_compare_engines)
