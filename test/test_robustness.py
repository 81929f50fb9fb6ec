"""The tracking-tolerance study (dynmanip_core.robustness): its disturbance and its rates
against central differences, zero at the plan's ends; with no disturbance it is the plain
replay; a carry shrugs off a few milliradians but not a large fast wave; bad arguments are
refused by name."""
import math

import numpy as np
import pytest

from dynmanip_core.robustness import disturbance, tracking_tolerance
from dynmanip_core.simulator import replay_plan


@pytest.mark.parametrize("phase", [0.0, 1.0, math.pi])
def test_disturbance_rates_match_central_differences(phase):
    f = disturbance(2e-3, 4.0, phase, 0.3, 1.2)
    h = 1e-6
    for t in np.linspace(0.31, 1.49, 23):
        e, e1, e2 = f(t)
        assert e1 == pytest.approx((f(t + h)[0] - f(t - h)[0]) / (2 * h), rel=1e-6, abs=1e-9)
        assert e2 == pytest.approx((f(t + h)[1] - f(t - h)[1]) / (2 * h), rel=1e-6, abs=1e-7)
        assert abs(e) <= 2e-3 + 1e-15


def test_disturbance_vanishes_at_the_ends_and_outside():
    f = disturbance(1e-2, 3.0, 0.7, 0.5, 2.0)
    for t in (0.0, 0.5, 2.5, 3.0):
        assert f(t) == (0.0, 0.0, 0.0)
    for t in (0.5 + 1e-7, 2.5 - 1e-7):  # e, e' -> 0 continuously; e'' -> A 2 (pi/T)^2 g
        e, e1, _ = f(t)
        assert abs(e) < 1e-14 and abs(e1) < 1e-7


@pytest.mark.parametrize("kwargs, word", [
    ({"amplitude": -1e-3}, "amplitude"), ({"amplitude": math.nan}, "amplitude"),
    ({"frequency": 0.0}, "frequency"), ({"frequency": math.inf}, "frequency"),
    ({"duration": 0.0}, "duration"), ({"phase": math.nan}, "phase"),
])
def test_disturbance_refuses_bad_arguments_by_name(kwargs, word):
    args = {"amplitude": 1e-3, "frequency": 4.0, "phase": 0.0, "t0": 0.0, "duration": 1.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=word):
        disturbance(**args)


@pytest.mark.parametrize("amplitudes, word", [
    ((), "amplitudes"), ((1e-3, -1e-3), "amplitudes"), ((2e-3, 1e-3), "ascending"),
])
def test_tracking_tolerance_refuses_bad_ladders(library, carry, amplitudes, word):
    with pytest.raises(ValueError, match=word):
        tracking_tolerance(carry, library, 1.6, amplitudes=amplitudes)


def test_no_disturbance_is_the_plain_replay(library, carry):
    f = disturbance(0.0, 4.0, 0.0, float(carry.arm.t[0]), float(carry.arm.duration))
    a = replay_plan(carry, library, 1.6)
    b = replay_plan(carry, library, 1.6, arm_offset=f)
    np.testing.assert_array_equal(a.sim.x, b.sim.x)
    np.testing.assert_array_equal(a.sim.phi, b.sim.phi)


def test_a_carry_tolerates_milliradians_not_a_large_fast_wave(library, carry):
    """5 mrad at 4 Hz is at most 3.2 rad/s^2: the carry (mu 0.33 needed, 1.6 true) holds.
    0.3 rad at 4 Hz swings the arm at up to about 190 rad/s^2, 38 m/s^2 at the block:
    no friction holds that, and the study must say so."""
    seen = []
    r = tracking_tolerance(carry, library, 1.6, amplitudes=(5e-3, 0.3),
                           phases=(0.0, math.pi), progress=seen.append)
    assert r.nominal.reached
    assert r.tolerated == 5e-3
    assert r.failure is not None and r.failure.amplitude == 0.3 and not r.failure.reached
    assert [len(row) for row in seen] == [2, 2]
    assert "5.00 mrad" in r.summary() and "misses at 300.00 mrad" in r.summary()


def test_cli_reports_the_tolerance_and_refuses_misplaced_flags(carry, tmp_path, capsys):
    from dynmanip_ros.cli import main
    path = carry.save(tmp_path / "carry.json")
    assert main(["simulate", str(path), "--tolerance", "--amplitudes", "2,300",
                 "--settle", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "2.00 mrad: 4 of 4 phases reach the goal" in out
    assert ("carry: reaches the goal with tracking errors up to 2.00 mrad at 4 Hz; misses "
            "at 300.00 mrad") in out
    with pytest.raises(SystemExit) as stop:  # argparse refuses it
        main(["simulate", str(path), "--tolerance", "--amplitudes", "3,1"])
    assert stop.value.code == 2
    assert main(["simulate", str(path), "--frequency", "2"]) == 2  # needs --tolerance
    assert main(["simulate", "--tolerance"]) == 2  # needs a plan
    assert main(["simulate", str(path), "--tolerance", "--plot", "x.png"]) == 2
    err = capsys.readouterr().err
    assert "--frequency applies to --tolerance" in err and "needs a PLAN" in err
    assert "ascending" in err
