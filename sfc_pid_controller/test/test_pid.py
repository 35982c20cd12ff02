"""The PI law of the example controller (no ROS needed)."""
from sfc_pid_controller.pid_controller import PidConfig, next_q_tm

from sfc_contract.window import FLOW_WINDOW_M3S


def test_too_large_crystals_raise_the_cooling_flow_and_the_window_clamps_it():
    cfg = PidConfig()
    target = cfg.d90_max_m - cfg.d90_margin_m
    q, err = next_q_tm(target + 20e-6, 1e-5, None, cfg)
    assert q > 1e-5 and err > 0
    q, _ = next_q_tm(target - 20e-6, 1e-5, None, cfg)
    assert q < 1e-5
    q, _ = next_q_tm(target + 1.0, 1e-5, None, cfg)
    assert q == FLOW_WINDOW_M3S["q_tm_m3s"][1]
