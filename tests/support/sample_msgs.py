"""Sample instances of every sfc_interfaces message with non-default values in every field."""
from __future__ import annotations

import math

MESSAGE_TYPES = (
    "OutletMeasurement",
    "ParticleSizeDistribution",
    "FeedCondition",
    "FlowSetpoint",
    "NarxState",
    "MpcDiagnostics",
    "ModeRequest",
)


def _signed(msg, k: int, signer: str = "sfc_plant"):
    """The producer-authentication fields (sfc_contract.loop_auth) set to non-default values."""
    msg.signer_id = signer
    msg.signer_sequence = 2**62 + k
    msg.signer_tag = [(11 * i + k) % 256 for i in range(32)]
    return msg


def sample(type_name: str, seq: int = 0):
    """Return a message of `type_name` whose fields all differ from their defaults (seq varies it)."""
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    import sfc_interfaces.msg as m

    header = Header(stamp=Time(sec=50 * (seq + 1), nanosec=1234), frame_id="sfc_outlet")
    k = seq + 1
    if type_name == "OutletMeasurement":
        return _signed(m.OutletMeasurement(header=header, step=k, t_pm_k=316.2 + k, t_tm_k=316.1, c_pm_kgkg=0.18,
                                           d10_m=2.1e-4, d50_m=3.4e-4, d90_m=5.2e-4, particle_count=120 + k), k)
    if type_name == "ParticleSizeDistribution":
        return m.ParticleSizeDistribution(header=header, step=k, bin_edges_m=[0.0, 1e-4, 2e-4, 3e-4],
                                          counts=[1.0, 5.0 + k, 2.0])
    if type_name == "FeedCondition":
        return _signed(m.FeedCondition(header=header, step=k, w_cryst=0.01 / k, c_in_kgkg=0.19, t_pm_in_k=323.15,
                                       t_tm_in_k=323.15), k)
    if type_name == "FlowSetpoint":
        return _signed(m.FlowSetpoint(header=header, step=k, q_pm_m3s=20e-6 / 60, q_air_m3s=20e-6 / 60,
                                      q_tm_m3s=600e-6 / 60 + k * 1e-9, source=m.FlowSetpoint.SOURCE_MPC, held=True,
                                      controller_id="sfc_mpc_node", sequence=2**63 + k,
                                      auth_tag=[(7 * i + k) % 256 for i in range(32)]), k)
    if type_name == "NarxState":
        st = m.NarxState(header=header, step=k, lag=4,
                           output_names=["t_pm_k", "t_tm_k", "c_pm_kgkg", "d10_m", "d50_m", "d90_m"],
                           input_names=["q_pm_m3s", "q_tm_m3s", "q_air_m3s", "w_cryst"],
                           y_history=[float(i) + k for i in range(24)], u_history=[float(i) * 1e-7 for i in range(16)],
                           w_cryst=0.001, valid=True, reason=f"sample {k}")
        return _signed(st, k, "sfc_estimator")
    if type_name == "MpcDiagnostics":
        return _signed(m.MpcDiagnostics(header=header, step=k, model_kind="cqr", success=True, fallback=True,
                                status="Solve_Succeeded", solver_used="sqp", fallback_reason="test", solve_time_s=0.05,
                                iterations=12 + k,
                                cost=-4.25, stage_cost=-4.1, n_scenarios=3, horizon=2,
                                predicted_d90_m=[5.9e-4, 5.8e-4, 5.5e-4, 5.4e-4, 5.0e-4, 4.9e-4],
                                d90_max_m=6e-4, backoff_m=1e-5, q_pm_m3s=3.3e-7, q_air_m3s=3.3e-7,
                                q_tm_m3s=1e-5 * math.pi / 3), k, "sfc_mpc_node")
    if type_name == "ModeRequest":
        return _signed(m.ModeRequest(header=header, step=k, mode=m.ModeRequest.MODE_MANUAL), k, "sfc_operator")
    raise KeyError(type_name)


def to_dict(msg):
    """Plain-python view of a message (nested messages and arrays included), for equality checks."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {name: to_dict(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)) or type(msg).__name__ in ("array", "ndarray"):
        return [to_dict(v) for v in msg]
    if type(msg).__module__ == "numpy":          # the elements of a fixed-size array (uint8[32])
        return msg.item()
    return msg
