"""Your own controller as a Python block, in closed loop with the realistic LWR4+ arm FMU.

A controller is a :class:`rcm_cosim.cosim.block.DiscreteBlock`: it declares its sample time, its input
and output ports (with units), and implements ``compute(t, inputs) -> outputs`` on mappings of port
names (``q[1]`` ... ``q[7]``) to floats; state it keeps goes in ``reset``. The master runs it exactly as
it runs the packaged controllers (whose samples are compiled C behind the same interface).

This one is a joint-space law of our own for the example: it holds the start pose and moves joint 7
along a smooth sine, and corrects the measured error of joint 7 with a small integral term (the realistic
arm reports only what its FRI link measures: ``lwr.q_msr``, with latency, noise and quantisation).

Run::

    .venv/bin/python examples/own_controller.py
"""

from __future__ import annotations

import math

import numpy as np

from rcm_cosim import scenario
from rcm_cosim.cosim.block import DiscreteBlock, pack, unpack, vector
from rcm_cosim.cosim.master import Master
from rcm_cosim.cosim.system import System
from rcm_cosim.model import robot as robot_mod
from rcm_cosim.plants.build import ensure_fmus
from rcm_cosim.app import closedloop


class JointSine(DiscreteBlock):
    """Holds ``q_start`` (rad) and moves joint 7 by ``amplitude`` (rad) at ``frequency`` (Hz), with an
    integral correction ``k_i`` (1/s) of joint 7's measured error."""

    def __init__(self, q_start, dt=0.001, amplitude=0.05, frequency=0.5, k_i=2.0):
        super().__init__("ctrl", dt, vector("q", 7, "rad"),
                         {**vector("q_ref", 7, "rad"), **vector("qd_ref", 7, "rad/s")})
        self.q_start = np.asarray(q_start, dtype=float)
        self.amplitude, self.omega, self.k_i = amplitude, 2 * math.pi * frequency, k_i
        self.reset()

    def reset(self):
        super().reset()
        self.correction = 0.0  # rad

    def desired(self, t):
        """Joint angles (rad) and rates (rad/s) the law asks for at t (s)."""
        q, qd = self.q_start.copy(), np.zeros(7)
        q[6] += self.amplitude * math.sin(self.omega * t)
        qd[6] = self.amplitude * self.omega * math.cos(self.omega * t)
        return q, qd

    def compute(self, t, inputs):
        q_d, qd_d = self.desired(t)
        q_msr = unpack(inputs, "q", 7)
        self.correction += self.dt * self.k_i * (q_d[6] - q_msr[6])
        q_ref = q_d.copy()
        q_ref[6] += self.correction
        return {**pack("q_ref", q_ref), **pack("qd_ref", qd_d)}


def run(stop_time=2.0, scenario_name="experiment-one-sine"):
    """The block against the scenario's arm FMU from the scenario's start pose; returns the block and the
    recording."""
    s = scenario.load(scenario_name)
    fmus = ensure_fmus()
    q_start = closedloop.start_configuration(s, robot_mod.load(s.tool_length))
    start = scenario.arm_parameters(s)
    start.update({f"q0[{i}]": float(v) for i, v in enumerate(q_start, start=1)})
    start.update({f"q_ref[{i}]": float(v) for i, v in enumerate(q_start, start=1)})
    system = System("own-controller")
    system.add_fmu("lwr", fmus[s.plant.arm_fmu], start)
    block = system.add_block(JointSine(q_start))
    system.connect("lwr.q_msr" if s.plant.profile != "ideal" else "lwr.q", "ctrl.q")
    system.connect("ctrl.q_ref", "lwr.q_ref")
    system.connect("ctrl.qd_ref", "lwr.qd_ref")
    system.record("lwr.q")
    return block, Master().run(system, stop_time, s.step)


def main():
    block, rec = run()
    q = rec.vector("lwr.q", 7)
    q_d = np.array([block.desired(t)[0] for t in rec.time])
    late = rec.time > 0.5  # after the start-up transient
    print(f"{len(rec.time)} steps; joint 7 follows its sine ({block.amplitude} rad) within "
          f"{np.abs(q[late, 6] - q_d[late, 6]).max():.2e} rad; the other joints hold within "
          f"{np.abs(q[:, :6] - q_d[:, :6]).max():.2e} rad")


if __name__ == "__main__":
    main()
