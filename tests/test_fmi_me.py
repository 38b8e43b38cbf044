"""Tests of rcm_cosim.cosim.fmi.me, .integrators and .me_block: Model Exchange FMUs (FMI 2.0 and 3.0)
through the engine's integrators.

The LWR4plus FMU's ME interface against its CS interface, the adaptive method against fine fixed steps
and an ME plant in the master's closed loop; the test FMUs of tests/fmus: state events of the
BouncingBall against its closed form (every integrator), the no-progress guard at its Zeno point, the
Stair's time events and its request to terminate, the Feedthrough's discrete inputs set in event mode.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcm_cosim.app import closedloop
from rcm_cosim.model import robot as robot_mod
from rcm_cosim import scenario as scn
from rcm_cosim.cosim import Master
from rcm_cosim.cosim.fmi import FMU, CosimError, Integrator, MEBlock, MEModel, Terminated
from rcm_cosim.cosim.fmi.integrators import locate
from rcm_cosim.cosim.system import System, SystemDescriptionError
from rcm_cosim.cosim.tolerances import EVENT_TIME_TOL
from rcm_cosim.plants.build import ensure_fmus
from rcm_cosim.model.lwr4plus import LWR4PLUS

H, N = 1e-3, 200  # communication step (s), steps
H_INT = 5e-4  # the LWR4plus FMU's default h_internal (s): its CS interface's RK4 sub-step
OUTS = ([f"q[{i}]" for i in range(1, 8)] + [f"qd[{i}]" for i in range(1, 8)] + [f"p_tip[{i}]" for i in (1, 2, 3)]
        + [f"tau[{i}]" for i in range(1, 8)])
INS = [f"q_ref[{i}]" for i in range(1, 8)] + [f"qd_ref[{i}]" for i in range(1, 8)]


@pytest.fixture(scope="module")
def lwr():
    return ensure_fmus()["LWR4plus"]


def _inputs(q0, t):
    """A joint reference swinging 0.05 rad at 2 Hz (the servo works, the arm accelerates)."""
    a = 0.05 * np.sin(4 * np.pi * t)
    da = 0.05 * 4 * np.pi * np.cos(4 * np.pi * t)
    return np.concatenate([q0 + a, np.full(7, da)])


def _drive(model, start, q0, n=N, h=H):
    model.initialize(start, 0.0, n * h)
    r, w = model.reader(OUTS), model.writer(INS)
    order = [INS.index(x) for x in w.names]
    out = []
    try:
        for k in range(n + 1):
            t = k * h
            out.append(r.read(t).copy())
            if k == n:
                break
            w.values[:] = _inputs(q0, t)[order]
            w.write(t)
            model.do_step(t, h)
    finally:
        model.close()
    return np.array(out)


def _start(q0, **extra):
    s = {f"q0[{i}]": float(v) for i, v in enumerate(q0, 1)}
    s.update({f"q_ref[{i}]": float(v) for i, v in enumerate(q0, 1)})
    s.update(extra)
    return s


#: Internal RK4 step (s) of each arm FMU's CS interface (the elastic arm's with integrator 0: 5 per joint-control tick).
ARM_H_INT = {"LWR4plus": H_INT, "LWR4plusElastic": 1.0 / 15000.0}


@pytest.mark.parametrize("arm", list(ARM_H_INT))
def test_me_rk4_matches_cs(arm):
    """Same method (RK4), same sub-step rule and the same derivative code: only rounding differs. The
    tolerance 1e-12 rad (1e-10 rad/s) leaves ~1e4 ulp of q for the rounding of N * 2 sub-steps. The
    elastic arm's joint-control ticks are time events of its ME interface and sub-step ends of its CS
    interface: the same sub-steps (measured 9e-16 rad, 3e-13 rad/s, 2e-11 N m)."""
    path, h_int = ensure_fmus()[arm], ARM_H_INT[arm]
    q0 = np.array(LWR4PLUS.q_start)
    rk4 = {"integrator": 0} if arm == "LWR4plusElastic" else {}  # its CS default is the exponential RK4
    cs = _drive(FMU(path, "lwr"), _start(q0, h_internal=h_int, **rk4), q0)
    me = _drive(MEModel(path, "lwr", Integrator("rk4", h_int)), _start(q0, h_internal=h_int, **rk4), q0)
    assert np.abs(cs[:, :7] - cs[0, :7]).max() > 0.01  # the arm moves
    d = np.abs(me - cs)
    assert d[:, :7].max() < 1e-12 and d[:, 14:17].max() < 1e-12
    assert d[:, 7:14].max() < 1e-10 and d[:, 17:].max() < 1e-8


def test_adaptive_and_rk4_convergence(lwr):
    """DOP853 at tight tolerances as the reference: the RK4 error falls by ~2^4 when the sub-step halves
    (18.6 measured from 0.25 ms to 0.125 ms, still approaching 16 from above as the step shrinks)."""
    q0 = np.array(LWR4PLUS.q_start)
    n = 100
    ref = _drive(MEModel(lwr, "lwr", Integrator("DOP853", rtol=1e-12, atol=1e-14)), _start(q0), q0, n)
    err = [np.abs(_drive(MEModel(lwr, "lwr", Integrator("rk4", hs)), _start(q0), q0, n) - ref)[:, :7].max()
           for hs in (5e-4, 2.5e-4, 1.25e-4)]
    assert err[0] > err[1] > err[2] > 1e-11
    ratios = [err[0] / err[1], err[1] / err[2]]
    assert 14 < ratios[1] < 24 and ratios[1] < ratios[0]


def test_state_event_at_a_joint_limit(lwr):
    """Joint 7 is driven into its end stop: q crosses the limit back and forth, the event indicator
    changes sign, and the FMU's limit flag set at the events (ME) equals the one set at every step (CS)
    at every communication point; the states still agree with the CS interface."""
    q0 = np.array(LWR4PLUS.q_start)
    q_max = LWR4PLUS.links[6].q_max
    q0[6] = q_max - 0.002
    start = _start(q0)
    start["q_ref[7]"] = q_max + 0.05
    runs = {}
    for kind, model in (("cs", FMU(lwr, "lwr")), ("me", MEModel(lwr, "lwr", Integrator("rk4", H_INT)))):
        model.initialize(start, 0.0, 0.06)
        r = model.reader(["q[7]", "limit[7]"])
        rows = []
        for k in range(60):
            rows.append(dict(zip(r.names, r.read(k * H).tolist())))
            model.do_step(k * H, H)
        if kind == "me":
            assert model.events >= 2
        model.close()
        runs[kind] = rows
    q = {k: np.array([row["q[7]"] for row in v]) for k, v in runs.items()}
    flag = {k: np.array([row["limit[7]"] for row in v]) for k, v in runs.items()}
    assert (q["cs"] > q_max).any() and (flag["cs"] == 1).any() and (flag["cs"][1:] == 0).any()
    assert np.array_equal(flag["me"], flag["cs"])
    # ME splits the RK4 sub-step at the located crossing of q_max (where the end-stop torque jumps), CS
    # ends it on the grid; both carry RK4's error across the end stop's kink (its push changing sign,
    # which no indicator marks). Measured against DOP853 at rtol 1e-13: CS 4.7e-8 rad, ME 1.3e-7 rad;
    # ME - CS 7.9e-8 rad.
    assert np.abs(q["me"] - q["cs"]).max() < 2e-7


def test_me_plant_in_the_master_closed_loop():
    """The master runs the LWR4plus ME FMU as a block (MEBlock) in the scenario's loop; the tip path is
    the CS run's."""
    # the ideal arm alone (no abdominal wall FMU): the loop of the arm plant and the blocks
    sc = scn.replace(scn.load("experiment-one-sine"), **{"controller.kind": "mpc", "run.stop_time": 0.15,
                                                          "trajectory.hold": 0.02, "patient.wall": False,
                                                          "plant.profile": "ideal"})
    fmus = ensure_fmus()
    robot = robot_mod.load(sc.tool_length)
    q_start = closedloop.start_configuration(sc, robot)
    cs_sys, _ = closedloop.build_system(sc, fmus, robot, q_start)
    cs = Master(progress=False).run(cs_sys, sc.stop_time, sc.step)
    ref_sys, _ = closedloop.build_system(sc, fmus, robot, q_start)
    me_sys = System("me-loop")
    plant = MEBlock("lwr", fmus["LWR4plus"], sc.step, dict(ref_sys.fmus["lwr"].start), inputs=["q_ref", "qd_ref"],
                    integrator=Integrator("rk4", H_INT))
    me_sys.add_block(plant)
    for b in ref_sys.blocks.values():
        b.reset()
        me_sys.add_block(b)
    for c in ref_sys.connections:
        me_sys.connect(c.src, c.dst)
    try:
        me = Master(progress=False).run(me_sys, sc.stop_time, sc.step)
    finally:
        plant.close()
    a, b = cs.vector("lwr.p_tip", 3), me.vector("lwr.p_tip", 3)
    assert np.abs(a - a[0]).max() > 1e-6
    assert np.abs(a - b).max() < 1e-12


def test_me_errors_name_the_fmu(lwr, tmp_path):
    with pytest.raises(ValueError, match="Integrator.method 'bogus'"):
        Integrator("bogus")
    m = MEModel(lwr, "arm", Integrator("rk4", H_INT))
    m.initialize(_start(np.array(LWR4PLUS.q_start)), 0.0)
    with pytest.raises(CosimError, match="'arm'.*do_step from t = 0.5 s but the model is at 0.0 s"):
        m.do_step(0.5, H)
    w = m.writer(["q_ref[1]"])
    w.values[:] = [np.nan]
    with pytest.raises(CosimError, match="fmi2SetReal returned error.*non-finite values q_ref\\[1\\] = nan"):
        w.write(0.0)
    m.close()
    cs_only = ensure_fmus()["OrganMotion"]  # has both interfaces: fine
    MEModel(cs_only, "organ").close()


def test_me_fmu_as_a_system_component():
    """An FMU entry with a model_exchange integrator (System.add_fmu / from_dict) runs through its ME
    interface in the master and gives the CS run's tip path."""
    import dataclasses

    sc = scn.replace(scn.load("experiment-one-sine"), **{"controller.kind": "mpc", "run.stop_time": 0.1, "plant.profile": "ideal",
                                                          "trajectory.hold": 0.02})
    fmus = ensure_fmus()
    robot = robot_mod.load(sc.tool_length)
    q_start = closedloop.start_configuration(sc, robot)
    cs_sys, _ = closedloop.build_system(sc, fmus, robot, q_start)
    cs = Master(progress=False).run(cs_sys, sc.stop_time, sc.step)
    me_sys, _ = closedloop.build_system(sc, fmus, robot, q_start)
    me_sys.fmus["lwr"] = dataclasses.replace(me_sys.fmus["lwr"], integrator=Integrator("rk4", H_INT))
    assert me_sys.to_dict()["fmus"]["lwr"]["model_exchange"]["method"] == "rk4"
    me = Master(progress=False).run(me_sys, sc.stop_time, sc.step)
    a, b = cs.vector("lwr.p_tip", 3), me.vector("lwr.p_tip", 3)
    assert np.abs(a - a[0]).max() > 1e-7
    assert np.abs(a - b).max() < 1e-12


def test_model_exchange_field_is_validated(tmp_path):
    fmus = ensure_fmus()
    with pytest.raises(SystemDescriptionError, match=r"fmus.arm.model_exchange"):
        System.from_dict({"fmus": {"arm": {"path": str(fmus["LWR4plus"]), "model_exchange": {"method": "bogus"}}}})


# -- the test FMUs of tests/fmus ----------------------------------------------------------------

VERSIONS = ("2.0", "3.0")
G, E, H0, V_MIN = 9.81, 0.7, 1.0, 0.1  # the BouncingBall's default parameters


def ball(t: float) -> tuple[float, float, int]:
    """Height (m), velocity (m/s) and bounces at ``t`` (s) of the default BouncingBall (closed form)."""
    t_hit = math.sqrt(2 * H0 / G)
    if t < t_hit:
        return H0 - G * t * t / 2, -G * t, 0
    v, n = G * t_hit, 0
    while True:
        n += 1
        up = E * v
        if up < V_MIN:  # the ball rests
            return 0.0, 0.0, n
        if t < t_hit + 2 * up / G:
            s = t - t_hit
            return up * s - G * s * s / 2, up - G * s, n
        t_hit, v = t_hit + 2 * up / G, up


def _ball_run(path, integrator, h=0.01, n=300):
    with MEModel(path, "ball", integrator) as m:
        m.initialize()
        r = m.reader(["h", "v", "bounces"])
        rows = [r.read(0.0).copy()]
        for k in range(n):
            m.do_step(k * h, h)
            rows.append(r.read((k + 1) * h).copy())
        return np.array(rows), m.events


# integrators exact for the flight parabola (their error is the event location's), then others
EXACT = [Integrator("rk4", 1e-3), Integrator("rk4"), Integrator("RK45"), Integrator("DOP853")]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("integrator", EXACT + [Integrator("LSODA")], ids=lambda i: f"{i.method}-{i.step}")
def test_bouncing_ball_state_events_located(test_fmus, version, integrator):
    """Every impact is located and updated past the crossing: heights, velocities and the bounce counter
    at every communication point equal the closed form (11 impacts, the last one leaves the ball at rest)."""
    rows, events = _ball_run(test_fmus[("BouncingBall", version)], integrator)
    ref = np.array([ball(k * 0.01) for k in range(301)])
    assert np.array_equal(rows[:, 2], ref[:, 2]) and rows[-1, 2] == 11
    # measured: 1e-11 m and 3.5e-10 m/s for the exact ones; LSODA 2.3e-7 m and 3.1e-6 m/s
    tol_h, tol_v = (1e-9, 1e-8) if integrator in EXACT else (1e-5, 1e-4)
    assert np.abs(rows[:, 0] - ref[:, 0]).max() < tol_h
    assert np.abs(rows[:, 1] - ref[:, 1]).max() < tol_v
    # each impact, and each rise of h through 0 right after it (an event the FMU leaves unchanged)
    assert events == 21


@pytest.mark.parametrize("version", VERSIONS)
def test_no_progress_guard_stops_a_zeno_run(test_fmus, version):
    """With v_min ~ 0 the impacts accumulate at t* = t1 + 2 e v1 / (g (1 - e)): the guard stops the run
    there with a CosimError that names the FMU and the time, instead of looping forever."""
    t1 = math.sqrt(2 * H0 / G)
    t_zeno = t1 + 2 * E * G * t1 / (G * (1 - E))
    with MEModel(test_fmus[("BouncingBall", version)], "ball", Integrator("RK45")) as m:
        m.initialize({"v_min": 1e-300})
        with pytest.raises(CosimError, match=r"'ball'.*no progress in time: 101 events within") as ei:
            for k in range(300):
                m.do_step(k * 0.01, 0.01)
    e = ei.value
    assert e.component == "ball" and e.status == "no progress" and e.time == pytest.approx(t_zeno, abs=1e-6)
    assert f"t = {e.time!r} s" in str(e)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("integrator", [Integrator("rk4", 1e-3), Integrator("euler"), Integrator("RK45")],
                         ids=lambda i: i.method)
def test_stair_time_events_and_terminate(test_fmus, version, integrator):
    """Time events every 0.25 s fall between the 0.1 s communication points: the counter steps exactly
    there; at t_stop = 3.5 s the event update asks to terminate: Terminated (not an error) at 3.5 s."""
    with MEModel(test_fmus[("Stair", version)], "stair", integrator) as m:
        m.initialize({"period": 0.25})
        r = m.reader(["counter"])
        seen = []
        with pytest.raises(Terminated) as ei:
            for k in range(100):
                seen.append(r.read(k * 0.1)[0])
                m.do_step(k * 0.1, 0.1)
        assert not isinstance(ei.value, CosimError) and m._state == "stopped"
        assert ei.value.time == 3.5 and ei.value.component == "stair" and k == 34
        assert m.get("counter")["counter"] == 1 + 14  # ticks at 0.25, 0.5, ..., 3.5
    expected = [1 + math.floor(round(k * 0.1 / 0.25, 9)) for k in range(35)]
    assert seen == expected


@pytest.mark.parametrize("version", VERSIONS)
def test_discrete_inputs_are_set_in_event_mode(test_fmus, version):
    """The Feedthrough ME FMU refuses a discrete input in continuous-time mode (its own check); through
    the writer a changed discrete input is set inside an event at the communication point, an unchanged
    one is not set again (no event), and a continuous input is set without an event."""
    names = ["Float64_continuous_input", "Float64_discrete_input", "Int32_input", "Boolean_input"]
    with MEModel(test_fmus[("Feedthrough", version)], "ft", Integrator("rk4")) as m:
        m.initialize()
        w = m.writer(names)
        r = m.reader([n.replace("input", "output") for n in w.names])
        raw = [g for g in w.groups if g.discrete]
        with pytest.raises(CosimError, match="discrete input can only be set in [Ee]vent"):
            w.send(raw, 0.0)  # what setting it directly in continuous-time mode would do
    with MEModel(test_fmus[("Feedthrough", version)], "ft", Integrator("rk4")) as m:
        m.initialize()
        w = m.writer(names)
        r = m.reader([n.replace("input", "output") for n in w.names])
        steps = [(0.5, 1.5, 7, 1), (0.75, 1.5, 7, 1), (0.75, -2.0, 7, 0)]  # continuous, discrete, int, bool
        for k, values in enumerate(steps):
            before = m.events
            w.values[:] = [dict(zip(names, values))[n] for n in w.names]
            w.write(k * 0.1)
            assert m.events == before + (0 if k == 1 else 1)  # an event only when a discrete value changed
            m.do_step(k * 0.1, 0.1)
            got = dict(zip(r.names, r.read((k + 1) * 0.1).tolist()))
            assert [got[n.replace("input", "output")] for n in names] == list(values)


def test_fmi3_model_exchange_runs_like_fmi2(test_fmus):
    """FMI 3.0 Model Exchange (refused before) gives the FMI 2.0 run's numbers, bit for bit."""
    a, _ = _ball_run(test_fmus[("BouncingBall", "2.0")], Integrator("rk4", 1e-3), n=100)
    b, _ = _ball_run(test_fmus[("BouncingBall", "3.0")], Integrator("rk4", 1e-3), n=100)
    assert np.array_equal(a, b)


def test_me_block_runs_an_fmi3_fmu(test_fmus):
    """MEBlock (an ME FMU as a master block) on the FMI 3.0 ball: one sample late, the closed form."""
    blk = MEBlock("ball", test_fmus[("BouncingBall", "3.0")], 0.01, outputs=["h", "bounces"],
                  integrator=Integrator("rk4"))
    try:
        out = blk.initial_outputs(0.0, {})
        assert out["h"] == H0
        for k in range(100):
            out = blk.compute(k * 0.01, {})
        h, _, n = ball(1.0)
        assert out["h"] == pytest.approx(h, abs=1e-9) and out["bounces"] == n
    finally:
        blk.close()


def test_locate_ends_just_past_the_crossing():
    """Bisection keeps the crossing inside (a, b] and returns b: past it, within EVENT_TIME_TOL."""
    for t_cross, (ta, tb) in ((0.3, (0.0, 1.0)), (1000.123, (1000.0, 1000.5)), (0.25, (0.25 - 1e-15, 0.3))):
        b = locate(lambda s: s > t_cross, ta, tb)
        assert t_cross < b <= t_cross + 2 * EVENT_TIME_TOL * max(1.0, t_cross)


@pytest.mark.parametrize("kwargs, words", [(dict(method="rk5"), "Integrator.method 'rk5'"),
                                           (dict(step=0.0), "step = 0.0 s must be finite and > 0"),
                                           (dict(rtol=0.0), "tolerances must be > 0"),
                                           (dict(max_stalled_events=0), "max_stalled_events = 0")])
def test_integrator_settings_are_checked(kwargs, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(")):
        Integrator(**kwargs)
