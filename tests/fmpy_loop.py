"""The closed loop of the plant FMUs and a controller FMU run with FMPy's FMU2Slave classes, and the
scenarios the controller FMU tests use (shared by test_exchange_controller_fmu, the PythonFMU controller,
and test_exchange_native_fmu, the native one)."""

from __future__ import annotations

import fmpy
import numpy as np
from fmpy.fmi2 import FMU2Slave

from rcm_cosim import scenario as scn
from rcm_cosim.app import closedloop
from rcm_cosim.model import robot as robot_mod
from rcm_cosim.plants.build import ensure_fmus

CASES = {  # kind -> scenario embedded
    "mpc-fuzzy": "experiment-two-sine",
    "mpc": "experiment-one-zigzag",
    "decoupled": "experiment-one-sine",
}
HOLD = {"trajectory.hold": 0.02}  # the path moves from 20 ms on: short runs see the loop work
IDEAL = {"plant.profile": "ideal"}  # these agreements were established on the ideal arm: kept there


def scenario(kind, **over):
    return scn.replace(scn.load(CASES[kind]), **{"controller.kind": kind, **HOLD, **IDEAL, **over})



def fmpy_loop(scenario, ctrl_fmu, ctrl_params, stop_time):
    """The closed loop of build_system with the controller block replaced by the controller FMU, run with
    FMPy's FMU2Slave: at each t_k read the outputs and set the inputs, then step all FMUs. Jacobi, but for
    the FMUs with direct feedthrough (the abdominal wall's force, the organ's contact force): their outputs
    are read after their inputs were set from t_k, as the master does."""
    fmus = ensure_fmus()
    robot = robot_mod.load(scenario.tool_length)
    q_start = closedloop.start_configuration(scenario, robot)
    system, _ = closedloop.build_system(scenario, fmus, robot, q_start)
    plan = system.validate()
    specs = {s.name: (s.path, dict(s.start)) for s in plan.fmus}
    specs["ctrl"] = (ctrl_fmu, ctrl_params)
    slaves, vrs = {}, {}
    for name, (path, start) in specs.items():
        md = fmpy.read_model_description(str(path))
        vrs[name] = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
        f = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        for k, val in start.items():
            vr, typ = vrs[name][k]
            {"Real": lambda: f.setReal([vr], [float(val)]), "Integer": lambda: f.setInteger([vr], [int(val)]),
             "Boolean": lambda: f.setBoolean([vr], [bool(val)])}[typ]()
        f.enterInitializationMode()
        f.exitInitializationMode()
        slaves[name] = f
    links = [(a.component, a.variable, b.component, b.variable) for a, b in plan.connections
             if "ref" not in (a.component, b.component)]
    feedthrough = ("organ", "wall")  # read last: their outputs at t_k depend on their inputs at t_k
    links = [x for x in links if x[0] not in feedthrough] + [x for x in links if x[0] in feedthrough]
    h = scenario.step
    n = round(stop_time / h)
    tips = np.empty((n + 1, 3))
    tip_vr = [vrs["lwr"][f"p_tip[{i}]"][0] for i in (1, 2, 3)]
    try:
        for k in range(n + 1):
            t = k * h
            tips[k] = slaves["lwr"].getReal(tip_vr)
            if k == n:
                break
            first = [x for x in links if x[0] not in feedthrough]
            for group in (first, links[len(first):]):
                vals = [slaves[a].getReal([vrs[a][va][0]])[0] for a, va, _, _ in group]
                for (_, _, b, vb), v in zip(group, vals):
                    slaves[b].setReal([vrs[b][vb][0]], [v])
            for f in slaves.values():
                f.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    finally:
        for f in slaves.values():
            f.terminate()
            f.freeInstance()
    return tips
