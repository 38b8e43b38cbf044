"""CPU time of the arm FMUs' fmi2DoStep without Python in the loop, and where it goes.

A small C driver (written and compiled into a temporary folder, against FMPy's FMI 2.0 headers) loads the
FMU's binary, initialises it with its defaults and calls fmi2SetReal (q_ref, a 0.05 rad, 0.5 Hz sine on every
joint) and fmi2DoStep (1 ms) ``--steps`` times, timing the loop with the thread's CPU clock (so that other
processes on a loaded machine count little). With ``--perf`` the driver runs under ``perf record`` and the
busiest functions are printed (``perf report``; needs the perf tool). With ``--baseline REV`` (default
``main``) the FMUs built from that revision's plant sources are measured too, alternating with this tree's.

Usage::

    python benchmarks/profile_fmu_step.py [--steps 3000] [--repeat 5] [--baseline main] [--perf]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from fmpy import extract, read_model_description

from rcm_cosim.plants.build import fmu_path
from rcm_cosim.plants.compiler import fmi_header_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fmu_step import ARMS, build_baseline  # noqa: E402  (a sibling script)

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...)
{
    (void)e, (void)n, (void)s, (void)c;
    fprintf(stderr, "%s\n", m);
}

/* driver SO GUID STEPS VR_Q_REF1 Q0[1..7]: CPU microseconds per step on stdout */
int main(int argc, char **argv)
{
    void *h;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c;
    fmi2ValueReference vr[7];
    double q0[7];
    struct timespec a, b;
    int n, k, i;
    if (argc != 12 || (h = dlopen(argv[1], RTLD_NOW)) == NULL) {
        fprintf(stderr, "usage: driver SO GUID STEPS VR q0[7] (%s)\n", argc == 12 ? dlerror() : "arguments");
        return 2;
    }
    n = atoi(argv[3]);
    for (k = 0; k < 7; ++k) {
        vr[k] = (fmi2ValueReference)(atoi(argv[4]) + k);
        q0[k] = atof(argv[5 + k]);
    }
    c = ((fmi2InstantiateTYPE *)dlsym(h, "fmi2Instantiate"))("d", fmi2CoSimulation, argv[2], "", &cb, 0, 0);
    if (c == NULL) {
        return 3;
    }
    ((fmi2SetupExperimentTYPE *)dlsym(h, "fmi2SetupExperiment"))(c, 0, 0.0, 0.0, 0, 0.0);
    ((fmi2EnterInitializationModeTYPE *)dlsym(h, "fmi2EnterInitializationMode"))(c);
    ((fmi2ExitInitializationModeTYPE *)dlsym(h, "fmi2ExitInitializationMode"))(c);
    fmi2SetRealTYPE *set = (fmi2SetRealTYPE *)dlsym(h, "fmi2SetReal");
    fmi2DoStepTYPE *step = (fmi2DoStepTYPE *)dlsym(h, "fmi2DoStep");
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &a);
    for (i = 0; i < n; ++i) {
        double t = i * 1e-3, u[7];
        for (k = 0; k < 7; ++k) {
            u[k] = q0[k] + 0.05 * sin(3.141592653589793 * t);
        }
        if (set(c, vr, 7, u) != fmi2OK || step(c, t, 1e-3, fmi2True) != fmi2OK) {
            fprintf(stderr, "step %d failed\n", i);
            return 4;
        }
    }
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &b);
    printf("%.4f\n", ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / 1e3 / n);
    return 0;
}
"""


def compile_driver(folder: Path) -> Path:
    """The driver's executable, compiled in ``folder``."""
    src, exe = folder / "driver.c", folder / "driver"
    src.write_text(DRIVER, encoding="utf-8")
    subprocess.run(["gcc", "-O2", "-std=c99", "-I", str(fmi_header_dir("2.0")), str(src), "-o", str(exe),
                    "-ldl", "-lm"], check=True)
    return exe


def driver_args(path: Path, unzipdir: str, steps: int) -> list[str]:
    """The driver's arguments for one extracted FMU."""
    md = read_model_description(str(path))
    var = {v.name: v for v in md.modelVariables}
    so = next(Path(unzipdir, "binaries").rglob(f"{md.coSimulation.modelIdentifier}.so"))
    return [str(so), md.guid, str(steps), str(var["q_ref[1]"].valueReference),
            *[str(var[f"q0[{i}]"].start) for i in range(1, 8)]]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--baseline", default="main", help="git revision measured beside this tree ('none': skip)")
    parser.add_argument("--perf", action="store_true", help="also profile this tree's FMUs with perf")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        exe = compile_driver(Path(tmp))
        builds = {"this tree": {name: fmu_path(name) for name in ARMS}}
        if args.baseline != "none":
            builds[f"baseline {args.baseline}"] = build_baseline(args.baseline, Path(tmp))
        dirs = {(label, name): extract(str(p)) for label, paths in builds.items() for name, p in paths.items()}
        best: dict = {}
        for _ in range(args.repeat):
            for (label, name), unzipdir in dirs.items():
                out = subprocess.run([str(exe), *driver_args(builds[label][name], unzipdir, args.steps)],
                                     capture_output=True, text=True, check=True)
                best[(label, name)] = min(best.get((label, name), float("inf")), float(out.stdout))
        print(f"fmi2SetReal + fmi2DoStep of 1 ms, {args.steps} steps, thread CPU time, best of {args.repeat}:")
        for name in ARMS:
            row = ", ".join(f"{label} {best[(label, name)]:7.2f} us" for label in builds)
            print(f"  {name}: {row}")
        if args.perf:
            for name in ARMS:
                data = Path(tmp) / f"{name}.perf"
                cmd = ["perf", "record", "-q", "-o", str(data), str(exe),
                       *driver_args(builds["this tree"][name], dirs[("this tree", name)], args.steps)]
                subprocess.run(cmd, capture_output=True, check=True)
                report = subprocess.run(["perf", "report", "-i", str(data), "--no-children", "--sort", "sym"],
                                        capture_output=True, text=True, check=True).stdout
                lines = [x for x in report.splitlines() if x.strip() and not x.startswith("#")]
                print(f"perf, {name} (this tree), busiest functions:")
                print("\n".join(lines[:12]))
        for unzipdir in dirs.values():
            shutil.rmtree(unzipdir, ignore_errors=True)


if __name__ == "__main__":
    main()
