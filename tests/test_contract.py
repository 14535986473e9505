"""The train/deploy contract: one rule for the features of a tick, per tick and vectorised."""

from __future__ import annotations

import numpy as np
import pytest

from skinlearn.record.contract import (
    ContractError,
    duty_in_force,
    feature_matrix,
    feature_sources,
    features,
    skin_frame_of_tick,
)


def test_per_tick_and_vectorised_forms_agree() -> None:
    rng = np.random.default_rng(0)
    duty = rng.uniform(0, 1, (50, 2))
    adc = rng.integers(0, 1024, (50, 2))
    sources = feature_sources(["pwm_a", "pwm_b", "skin_a", "skin_b"], ("A", "B"), ("B", "A"))
    assert sources == [("pwm", 0), ("pwm", 1), ("skin", 1), ("skin", 0)]
    x = feature_matrix(duty, adc, sources)
    for k in range(50):
        assert features(duty[k], adc[k], sources) == x[k].tolist()
    assert x[3].tolist() == [duty[3, 0], duty[3, 1], adc[3, 1], adc[3, 0]]
    with pytest.raises(ContractError, match="feature 'pwm_c' is not one this rig provides"):
        feature_sources(["pwm_c"], ("A", "B"), ("A", "B"))


def test_duty_in_force_is_the_previous_ticks_command() -> None:
    ticks = np.array([0, 1, 2, 3, 4, 5])
    # tick 3's command was lost; the vent on exit (tick -1) is no tick's command
    command_ticks = np.array([0, 1, 2, 4, 5, -1])
    duty = np.array([[0.1, 0], [0.2, 0], [0.3, 0], [0.5, 0], [0.6, 0], [0.0, 0]])
    d, known = duty_in_force(ticks, command_ticks, duty)
    assert d[:, 0].tolist() == [0.0, 0.1, 0.2, 0.3, 0.3, 0.5]
    assert known.tolist() == [True, True, True, True, False, True]
    d, known = duty_in_force(np.array([0, 1]), np.zeros(0, np.int64), np.zeros((0, 2)))
    assert d.tolist() == [[0, 0], [0, 0]] and known.tolist() == [True, False]


def test_skin_frame_of_tick_follows_the_logged_sequence_across_wraps() -> None:
    period = 4_000_000  # 250 Hz
    n = 3 * 65536 + 100  # three wraps of the u16 frame number
    frame_seq = np.arange(n) % 65536
    frame_log = np.arange(n, dtype=np.int64) * period
    frame_seq_lost = np.delete(frame_seq, 70000)  # one frame lost with a damaged chunk
    frame_log_lost = np.delete(frame_log, 70000)
    # ticks that read frames 5, 65541 (same number 5, one wrap later), 70000 (lost) and none
    tick_seq = np.array([5, 5, 70000 % 65536, -1])
    tick_log = np.array([5, 65541, 70000, 0]) * period + 1_000_000
    idx = skin_frame_of_tick(tick_seq, tick_log, frame_seq_lost, frame_log_lost)
    assert idx.tolist() == [5, 65541, -1, -1]
    # a frame received just after the tick's clock reading is the one it read
    idx = skin_frame_of_tick(np.array([7]), np.array([7 * period - 1]), frame_seq, frame_log)
    assert idx.tolist() == [7]
