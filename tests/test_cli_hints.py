"""rcm_cosim.cli.hints: a diverging run says which sample time, gains and poles make its loop unstable
and names the scenario tuned for that sample time; a stable loop gets no hint."""

import pytest

from rcm_cosim import scenario as sc
from rcm_cosim.cli.hints import divergence_hint, unstable_poles
from rcm_cosim.cli.main import main


def test_unstable_poles_are_named_with_modulus_and_frequency():
    # z = 1.2j: |z| = 1.2, angle pi/2 -> a quarter of the sampling frequency (250 Hz at 1 ms)
    text = unstable_poles([1.1, 0.5, 1.2j, -1.2j], dt=0.001)
    assert text == "z = 0+1.2j (|z| = 1.2, 250 Hz), z = 1.1+0j (|z| = 1.1, 0 Hz)"
    assert unstable_poles([0.5, 0.9j], dt=0.001) == ""


@pytest.mark.parametrize("name", ["experiment-two-sine", "experiment-two-sine-10ms"])
def test_the_packaged_weights_at_their_own_sample_time_get_no_hint(name):
    assert divergence_hint(sc.load(name)) is None


# the 1 ms weights before issue 11's retune: unstable at 10 ms (the retuned 1 ms weights are stable there,
# though they miss the requirement)
EARLIER_1MS_Q = [3000.0, 1700.0, 7600.0]


def test_the_1ms_weights_at_10ms_diverge_and_the_error_says_why(tmp_path, capsys):
    s = sc.replace(sc.load("experiment-two-sine"), **{"controller.dt": 0.01, "plant.profile": "ideal",
                                                      "controller.mpc.q": EARLIER_1MS_Q})
    hint = divergence_hint(s)
    assert "controller.dt = 0.01 s" in hint and "q = [3000, 1700, 7600]" in hint
    assert "outside the unit circle" in hint and "experiment-two-sine-10ms" in hint and "rcm-cosim analyse" in hint
    # the oracle: the co-simulation itself fails (the motion grows until the plane projection breaks)
    assert main(["run", "experiment-two-sine", "--set", "controller.dt=0.01", "--set", "plant.profile=ideal",
                 "--set", "controller.mpc.q=[3000.0, 1700.0, 7600.0]", "--stop-time", "3.5", "--quiet",
                 "--out", str(tmp_path / "div")]) == 2
    err = capsys.readouterr().err
    assert "failed at t = " in err and "hint: the controller loop is unstable at controller.dt = 0.01 s" in err
    assert "np.float64" not in err
