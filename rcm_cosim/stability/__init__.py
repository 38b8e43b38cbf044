"""Control-systems analysis of the per-plane MPC(-fuzzy) loop with python-control.

Modules
-------
models       LTI blocks from the controller's own ``MPCGains`` (``K_w``, ``K_x``, ``K_v``), virtual
             tool, delay, disturbance, arm; joined by signal name (``control.interconnect``); poles,
             offsets.
servo        The arm (IK + joint servo + FK) linearised from the arm FMU's Model Exchange
             derivatives (states found by name: link side, and motor side of an elastic-joint arm) and
             mapped to the planes; ZOH discretisation at the controller's ``T``.
margins      Gain (z = -1 included), phase, delay and disk margins; simultaneous margins of a multi-loop
             system and its characteristic loci; sensitivities; model mismatch; the margin requirement
             (on the worst of the per-loop, disk and simultaneous margins).
disturbance  Disturbance-to-error gains (breathing, harmonics, cardiac); sinusoid fit.
fuzzy        Frozen-basis linear view of the adaptive fuzzy compensator, its bound on ``gamma``,
             and the adapted compensator measured on the linearised loop.
tuning       ``Q``, ``R`` for required margins (default 6 dB, 45 deg; ``margins.Requirement``) with
             delay and arm.
crosscheck   Predicted against co-simulated disturbance gain (with and without fuzzy); the critical
             factor of a uniform gain change against the co-simulated stability boundary (bisection).
baseline     The decoupled baseline's loop linearised in joint space: its margins by the MPC's
             procedure and requirement, and its tuning.
analysis     Everything above for one scenario and plane, as typed results (``analyse``); the files
             (analysis.json, analysis.md, figures) are written by ``rcm_cosim.reporting.stability``.
"""
