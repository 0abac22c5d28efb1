"""The Rig contract: clipping, refusal of bad input, vent on every exit path."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from src.rig import RigError, make_rig
from src.rig.sim import SimRig
from tests.conftest import RecordingRig


def test_voltages_are_clipped_to_range(recording_rig):
    applied = recording_rig.apply([[-1, 2.5, 7], [5, 0, 5.0001]])
    assert np.array_equal(applied, [[0, 2.5, 5], [5, 0, 5]])
    assert np.array_equal(recording_rig.sent[-1], applied)
    assert recording_rig.sent[-1].min() >= 0 and recording_rig.sent[-1].max() <= 5


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_voltage_is_refused_and_rig_vented(recording_rig, bad):
    recording_rig.apply([1, 1, 1, 1, 1, 1])
    with pytest.raises(RigError, match=r"module 2 muscle center.*vented"):
        recording_rig.apply([1, 1, 1, 1, bad, 1])
    assert np.array_equal(recording_rig.sent[-1], np.zeros((2, 3)))
    assert all(np.isfinite(s).all() for s in recording_rig.sent)


def test_wrong_number_of_voltages_is_refused(recording_rig):
    with pytest.raises(RigError, match=r"expected 6 voltages.*shape \(3,\)"):
        recording_rig.apply([1, 2, 3])
    assert np.array_equal(recording_rig.sent[-1], np.zeros((2, 3)))


def test_context_manager_vents_on_exception():
    rig = RecordingRig()
    with pytest.raises(RuntimeError, match="boom"):
        with rig:
            rig.apply(np.full(6, 4.0))
            raise RuntimeError("boom")
    assert np.array_equal(rig.sent[-1], np.zeros((2, 3))) and rig.closed


def test_context_manager_vents_on_ctrl_c():
    rig = RecordingRig()
    with pytest.raises(KeyboardInterrupt):
        with rig:
            rig.apply(np.full(6, 4.0))
            raise KeyboardInterrupt
    assert np.array_equal(rig.sent[-1], np.zeros((2, 3)))


def test_context_manager_vents_on_sigterm():
    rig = RecordingRig()
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit):
        with rig:
            rig.apply(np.full(6, 4.0))
            os.kill(os.getpid(), signal.SIGTERM)
    assert np.array_equal(rig.sent[-1], np.zeros((2, 3)))
    assert signal.getsignal(signal.SIGTERM) is before  # handler restored


class InterruptedVent(RecordingRig):
    """A rig whose vent is on the wire when a second signal arrives (the operator presses Ctrl-C again)."""

    def __init__(self, signum: int) -> None:
        super().__init__(2)
        self.signum = signum

    def _send(self, volts: np.ndarray) -> None:
        if not volts.any():
            os.kill(os.getpid(), self.signum)
            time.sleep(0.05)  # the serial write takes this long; an undeferred signal lands here
        super()._send(volts)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_the_vent_waits_until_it_is_sent(signum):
    rig = InterruptedVent(signum)
    rig.apply(np.full((2, 3), 4.0))
    # the handlers an operator's process has (the suite may leave others behind): Ctrl-C raises, SIGTERM exits
    previous = {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler),
                signal.SIGTERM: signal.signal(signal.SIGTERM, lambda s, f: (_ for _ in ()).throw(SystemExit(128 + s)))}
    try:
        with pytest.raises((KeyboardInterrupt, SystemExit)):
            rig.vent()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    assert len(rig.sent) == 2 and not rig.sent[-1].any() and not rig.volts.any()


def test_module_count_is_checked():
    with pytest.raises(ValueError, match="n_modules must be 1..5"):
        RecordingRig(6)


def test_make_rig_builds_the_sim_and_rejects_unknown_kinds(rig_cfg):
    rig = make_rig(rig_cfg, 2)
    assert isinstance(rig, SimRig) and rig.n_modules == 2
    rig.close()
    with pytest.raises(ValueError, match="unknown kind 'robot'"):
        make_rig({**rig_cfg, "kind": "robot"}, 1)


def test_sim_rig_receives_clipped_controls(rig_cfg):
    with SimRig(rig_cfg, 1) as rig:
        rig.apply([9, -3, 2])
        assert np.array_equal(rig.data.ctrl, [5, 0, 2])
        with pytest.raises(RigError):
            rig.apply([np.nan, 0, 0])
        assert np.array_equal(rig.data.ctrl, [0, 0, 0])
    assert np.array_equal(rig.data.ctrl, [0, 0, 0])
