"""Tests of rcm_cosim.cosim.block: sample hits, zero-order hold, one-sample delay."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcm_cosim.cosim import CosimError, DiscreteBlock, FunctionBlock, GainBlock, SignalBlock
from rcm_cosim.cosim.block import Port, pack, unpack, vector


class Counter(DiscreteBlock):
    """Outputs the number of computations and the time of the last one."""

    def __init__(self, dt, **kw):
        super().__init__("cnt", dt, {"u": None}, {"n": None, "t": "s", "u": None}, **kw)
        self.reset()

    def reset(self):
        super().reset()
        self.count = 0

    def compute(self, t, inputs):
        self.count += 1
        return {"n": float(self.count), "t": t, "u": inputs["u"]}


@pytest.mark.parametrize("t0, h, m", [(0.0, 1e-3, 3), (0.1, 1e-3, 10), (-2.5, 0.01, 1), (7.3, 1e-4, 7)],
                         ids=["zero", "t0=0.1", "negative-t0", "odd"])
def test_sample_hits_at_integer_multiples(t0, h, m):
    b = Counter(m * h)
    hits = []
    for k in range(20 * m + 1):
        t = t0 + k * h
        y = b.step(t, {"u": float(k)})
        if y["n"] > len(hits):
            hits.append(k)
        # zero-order hold: the output is the one computed at the last hit
        assert y["t"] == t0 + (k // m) * m * h and y["u"] == float((k // m) * m)
    assert hits == list(range(0, 20 * m + 1, m))


def test_hits_tolerate_rounding_but_not_more():
    b = Counter(0.01)
    b.step(0.0, {"u": 0.0})
    b.step(0.01 - 1e-13, {"u": 1.0})  # within 1e-9 dt: the hit at 0.01
    assert b.count == 2
    b.step(0.02 - 1e-9, {"u": 2.0})  # 1e-7 dt early: not yet
    assert b.count == 2


def test_delay_applies_previous_result_and_initial_first():
    b = Counter(0.5, delay=True, initial={"u": -1.0})
    outs = [dict(b.step(k * 0.25, {"u": float(k)})) for k in range(7)]
    assert [o["u"] for o in outs] == [-1.0, -1.0, 0.0, 0.0, 2.0, 2.0, 4.0]
    assert [o["n"] for o in outs] == [0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0]


def test_output_before_step_gives_the_same_delayed_value():
    b = Counter(1.0, delay=True)
    assert b.output(0.0, {"u": 5.0})["u"] == 0.0
    assert b.step(0.0, {"u": 5.0})["u"] == 0.0
    assert b.output(1.0)["u"] == 5.0 and b.count == 1  # published without computing
    assert b.step(1.0, {"u": 6.0})["u"] == 5.0 and b.count == 2
    assert b.output(1.5)["u"] == 5.0  # held between hits
    with pytest.raises(CosimError, match="has no delay"):
        Counter(1.0).output(0.0)


def test_initial_outputs_can_use_first_inputs():
    class Hold(Counter):
        def initial_outputs(self, t, inputs):
            return {"n": 0.0, "t": t, "u": inputs["u"]}

    b = Hold(1.0, delay=True)
    assert b.step(0.0, {"u": 9.0})["u"] == 9.0


def test_discrete_integrator_closed_form():
    class Integrator(DiscreteBlock):
        def __init__(self, dt, gain, delay):
            super().__init__("int", dt, {"e": None}, {"x": None}, delay=delay)
            self.gain = gain
            self.reset()

        def reset(self):
            super().reset()
            self.x = 0.0

        def compute(self, t, inputs):
            self.x += self.gain * inputs["e"]
            return {"x": self.x}

    dt, g = 0.1, 0.3
    sig = SignalBlock("r", dt, {"r": None}, lambda t: 1.0)
    x = [0.0, 0.0]  # x_{-2}, x_{-1}
    for n in range(30):
        x.append(x[-1] + g * (1 - x[-2]))
    ref = x[1:]  # ref[n] = x_{n-1}
    for delay in (False, True):
        integ = Integrator(dt, g, delay)
        sig.reset()
        y_prev = 0.0
        for n in range(30):
            t = n * dt
            r = sig.step(t, {})["r"]
            y = integ.step(t, {"e": r - y_prev})["x"]
            # e_n = 1 - y_{n-1}; without delay y_n = x_n = 1 - (1 - g)^(n + 1)
            if not delay:
                assert y == pytest.approx(1 - (1 - g) ** (n + 1), abs=1e-14)
            else:  # y_n = x_{n-1}, x_n = x_{n-1} + g (1 - x_{n-2}); x_{-1} = x_{-2} = 0
                assert y == pytest.approx(ref[n], abs=1e-14)
            y_prev = y


def test_reset_restarts_time_and_state():
    b = Counter(1.0, delay=True)
    for k in range(3):
        b.step(float(k), {"u": float(k)})
    b.reset()
    assert b.count == 0
    y = b.step(10.0, {"u": 1.0})  # new time origin
    assert y["u"] == 0.0 and b.count == 1
    assert b.step(10.5, {"u": 2.0})["u"] == 0.0 and b.step(11.0, {"u": 3.0})["u"] == 1.0


def test_time_going_backwards_is_an_error():
    b = Counter(1.0)
    b.step(1.0, {"u": 0.0})
    b.step(1.5, {"u": 0.0})
    with pytest.raises(CosimError, match=r"block 'cnt': time went backwards \(1.2 s after 1.5 s\)"):
        b.step(1.2, {"u": 0.0})


@pytest.mark.parametrize("ret, msg", [
    ({"x": 1.0}, r"at t = 0.5 s returned missing outputs y$"),
    ({"x": 1.0, "z": 2.0}, r"missing outputs y; undeclared outputs z"),
    ({"x": 1.0, "y": 1.0, "yy": 0.0}, r"undeclared outputs yy; close matches: y"),
    ([1.0, 2.0], r"returned list at t = 0.5 s; expected a mapping"),
], ids=["missing", "missing+extra", "extra", "not-a-mapping"])
def test_bad_compute_result_names_block_output_time(ret, msg):
    b = FunctionBlock("ctl", 0.5, (), ["x", "y"], lambda t, u: ret if t > 0 else {"x": 0.0, "y": 0.0})
    b.step(0.0, {})
    with pytest.raises(CosimError, match=msg) as ei:
        b.step(0.5, {})
    assert ei.value.component == "ctl" and ei.value.time == 0.5


@pytest.mark.parametrize("kw, msg", [
    (dict(name="a.b", dt=1.0), r"invalid block name 'a.b'"),
    (dict(name="ok", dt=0.0), r"block 'ok': sample time dt = 0.0 s must be finite and > 0"),
    (dict(name="ok", dt=math.nan), r"sample time dt = nan s"),
    (dict(name="ok", dt=1.0, outputs=["y", "y"]), r"output 'y' declared twice"),
    (dict(name="ok", dt=1.0, outputs=["y"], initial={"z": 1.0}), r"initial value for unknown output 'z'"),
], ids=["dot-name", "zero-dt", "nan-dt", "duplicate-port", "bad-initial"])
def test_bad_construction(kw, msg):
    with pytest.raises(CosimError, match=msg):
        DiscreteBlock(**kw)


def test_ports_and_units():
    b = DiscreteBlock("b", 1.0, {**vector("q", 2, "rad"), "f": "N"}, [("y", "m"), Port("z"), "w"])
    assert b.input_names == ("q[1]", "q[2]", "f") and b.output_names == ("y", "z", "w")
    assert b.units == {"q[1]": "rad", "q[2]": "rad", "f": "N", "y": "m", "z": None, "w": None}
    with pytest.raises(NotImplementedError):
        b.step(0.0, {})


def test_pack_unpack_roundtrip():
    d = pack("q", np.array([1.0, 2.0, 3.0]))
    assert d == {"q[1]": 1.0, "q[2]": 2.0, "q[3]": 3.0}
    assert unpack(d, "q", 3).tolist() == [1.0, 2.0, 3.0]


def test_signal_block_return_forms():
    one = SignalBlock("s", 0.1, ["a"], lambda t: 2 * t)
    assert one.step(0.5, {}) == {"a": 1.0}
    two = SignalBlock("s2", 0.1, ["a", "b"], lambda t: np.array([t, -t]))
    assert two.step(0.5, {}) == {"a": 0.5, "b": -0.5}
    bad = SignalBlock("s3", 0.1, ["a", "b"], lambda t: [t])
    with pytest.raises(CosimError, match=r"block 's3': fn returned 1 values at t = 0 s for 2 outputs"):
        bad.step(0.0, {})


def test_gain_block():
    g = GainBlock("g", 0.1, [[1.0, 2.0], [0.0, -1.0], [3.0, 0.0]], ["a", "b"], ["x", "y", "z"], offset=1.0)
    assert g.step(0.0, {"a": 1.0, "b": 10.0}) == {"x": 22.0, "y": -9.0, "z": 4.0}
    s = GainBlock("s", 0.1, 2.0, ["a", "b"], ["x", "y"])
    assert s.step(0.0, {"a": 1.0, "b": -3.0}) == {"x": 2.0, "y": -6.0}
    with pytest.raises(CosimError, match=r"gain has shape \(2,\), expected \(1, 2\)"):
        GainBlock("bad", 0.1, [1.0, 2.0], ["a", "b"], ["x"])
    with pytest.raises(CosimError, match="a scalar gain needs as many outputs as inputs"):
        GainBlock("bad", 0.1, 1.0, ["a", "b"], ["x"])


# -- the array path (step_array / output_array / compute_array) -----------------------------------


def _both_paths(make, times, inputs):
    """Outputs of two fresh blocks from ``make()`` at ``times``: one through the mapping calls, one
    through the array calls (a delayed block publishes with output/output_array first, as the master
    does); each as a (steps, outputs) array."""
    by_map, by_array = make(), make()
    by_map.reset()
    by_array.reset()
    rows_map, rows_array = [], []
    for k, (t, u) in enumerate(zip(times, inputs)):
        mapping = dict(zip(by_map.input_names, u))
        if by_map.delay:
            first = mapping if k == 0 else None
            out = by_map.output(t, first)
            out_a = by_array.output_array(t, np.array(u) if k == 0 else None)
            assert [out[n] for n in by_map.output_names] == out_a.tolist()
        y = by_map.step(t, mapping)
        rows_map.append([y[n] for n in by_map.output_names])
        rows_array.append(by_array.step_array(t, np.array(u, dtype=float)).tolist())
    return np.array(rows_map), np.array(rows_array)


@pytest.mark.parametrize("delay", [False, True], ids=["undelayed", "delayed"])
def test_array_path_equals_mapping_path_for_a_compute_only_block(delay):
    times = [k * 0.25 for k in range(9)]
    inputs = [[math.sin(3.0 * t) + 0.1 * k] for k, t in enumerate(times)]
    a, b = _both_paths(lambda: Counter(0.5, delay=delay, initial={"u": -2.0}), times, inputs)
    assert np.array_equal(a, b)
    # five computations (hits 0, 0.5 .. 2), held between; delayed, the last one is applied at the next hit
    assert a[:, 0].max() == (4.0 if delay else 5.0)
    assert a[0, 2] == (-2.0 if delay else inputs[0][0])


@pytest.mark.parametrize("delay", [False, True], ids=["undelayed", "delayed"])
@pytest.mark.parametrize("kind", ["signal-seq", "signal-map", "signal-scalar", "gain", "function"])
def test_array_path_equals_mapping_path_for_the_library_blocks(kind, delay):
    make = {
        "signal-seq": lambda: SignalBlock("s", 0.1, ["a", "b"], lambda t: np.array([t, math.exp(-t)]), delay=delay),
        "signal-map": lambda: SignalBlock("s", 0.1, ["a", "b"], lambda t: {"b": 2 * t, "a": math.cos(t)},
                                          delay=delay),
        "signal-scalar": lambda: SignalBlock("s", 0.1, ["a"], lambda t: 1.0 / (1.0 + t), delay=delay),
        "gain": lambda: GainBlock("g", 0.1, [[0.3, -1.7], [2.1, 0.9], [1e-3, 7.0]], ["u", "v"], ["x", "y", "z"],
                                  offset=[0.1, 0.2, -0.3], delay=delay),
        "function": lambda: FunctionBlock("f", 0.1, ["u", "v"], ["p", "q"],
                                          lambda t, i: {"q": i["u"] * i["v"], "p": math.atan2(i["v"], i["u"]) + t},
                                          delay=delay),
    }[kind]
    times = [k * 0.05 for k in range(21)]
    inputs = [[math.sin(7.0 * t) + 0.3, math.cos(5.0 * t) / 3.0] for t in times]
    ins = inputs if kind in ("gain", "function") else [[] for _ in times]
    a, b = _both_paths(make, times, ins)
    assert np.array_equal(a, b) and np.ptp(a) > 0.1


def test_array_results_are_the_blocks_own_copies():
    class Reuse(DiscreteBlock):  # a compiled-style block: reuses one output buffer
        def __init__(self):
            super().__init__("r", 1.0, ["u"], ["y"], delay=True)
            self.buf = np.zeros(1)

        def compute_array(self, t, u):
            self.buf[0] = 2.0 * u[0]
            return self.buf

    b = Reuse()
    u = np.array([1.0])
    assert b.step_array(0.0, u).tolist() == [0.0]
    u[0] = 5.0  # the caller reuses its input buffer too
    assert b.step_array(1.0, u).tolist() == [2.0]
    assert b.step_array(2.0, np.array([7.0])).tolist() == [10.0]  # not the buffer's 14.0


@pytest.mark.parametrize("ret, msg", [
    (np.zeros(3), r"compute_array returned shape \(3,\) at t = 0 s; expected \(2,\)"),
    ("ab", r"compute_array returned str at t = 0 s, not an array of numbers"),
], ids=["wrong-length", "not-numbers"])
def test_bad_compute_array_result_names_block_and_time(ret, msg):
    class Bad(DiscreteBlock):
        def compute_array(self, t, u):
            return ret

    with pytest.raises(CosimError, match=msg) as ei:
        Bad("bad", 1.0, (), ["x", "y"]).step_array(0.0, np.zeros(0))
    assert ei.value.component == "bad" and ei.value.time == 0.0


def test_default_compute_array_checks_the_mapping_as_compute_does():
    b = FunctionBlock("ctl", 0.5, ["u"], ["x", "y"], lambda t, u: {"x": u["u"]})
    with pytest.raises(CosimError, match=r"block 'ctl': compute at t = 0 s returned missing outputs y"):
        b.step_array(0.0, np.array([1.0]))


def test_mixing_mapping_and_array_calls_needs_a_reset():
    b = Counter(1.0)
    b.step(0.0, {"u": 1.0})
    with pytest.raises(CosimError, match=r"block 'cnt': array call at t = 1 s after mapping calls"):
        b.step_array(1.0, np.array([2.0]))
    b.reset()
    assert b.step_array(0.0, np.array([3.0])).tolist() == [1.0, 0.0, 3.0]
