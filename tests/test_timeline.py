"""Timeline: hand-checked durations and data volume."""
import dataclasses

import pytest

from twin.planner.timeline import build_timeline, configuration_shooting_s, stack_time


def test_stack_time_hand_checked():
    # 3 shots of 1 s, overhead 0.5, download 2: 3 + 2 + 2 (waits) + 0.5 (last overhead)
    assert stack_time([1, 1, 1], 0.5, 2.0) == pytest.approx(7.5)
    assert stack_time([1, 1, 1], 0.5, 2.0, last_overlaps=False) == pytest.approx(9.0)


def test_download_overlaps_move(rig):
    cam = dataclasses.replace(rig.camera, download_s=2.5)
    r = dataclasses.replace(rig, camera=cam)
    shoot = configuration_shooting_s(r)
    short = build_timeline(r, [0.1, 0.1])  # moves shorter than the download: the rig waits
    long = build_timeline(r, [10.0, 10.0])  # moves longer: the download is hidden
    assert short.config_start_s[1] - short.config_end_s[0] == pytest.approx(2.5)
    assert long.config_start_s[1] - long.config_end_s[0] == pytest.approx(10.0 + r.settle_s)
    assert long.config_end_s[1] - long.config_start_s[1] == pytest.approx(shoot)


def test_data_volume(rig):
    tl = build_timeline(rig, [1.0] * 10)
    p = rig.protocol
    per = 1 + len(p.exposure_stack_s)
    cal = p.calibration.modeling_views + p.calibration.target_views + 2 * len(p.exposure_stack_s)
    assert tl.n_shots == 10 * per + cal
    assert tl.data_volume_bytes == tl.n_shots * rig.camera.raw_file_bytes


def test_budget_warning(rig):
    r = dataclasses.replace(rig, protocol=dataclasses.replace(rig.protocol, budget_hours=0.01))
    assert build_timeline(r, [1.0] * 10).over_budget
    assert not build_timeline(rig, [1.0] * 10).over_budget
