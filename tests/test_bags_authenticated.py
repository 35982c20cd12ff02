"""A run's bag read through its key ring (sfc_experiments.authenticated): the recorder keeps a rogue's forged
and replayed samples as evidence, and without the ring they are what the KPIs and the completeness
check read (the last outlet of a step decides its d90); with the ring only the producers' signed
samples count. Real MCAP bags of real sfc_interfaces messages, signed by the real signers."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from sfc_bags.writer import BagWriter
from sfc_contract import loop_auth as la

ROOT = Path(__file__).resolve().parents[1]
PREFIXES = (str(ROOT / "ros_ws" / "install"),)
LIMIT_M = 600e-6
#: the plant's d90 per step: steps 1 and 3 above the limit
D90_M = [500e-6, 650e-6, 550e-6, 700e-6, 580e-6, 590e-6]
TYPES = {"/sfc/plant/outlet": "sfc_interfaces/msg/OutletMeasurement",
         "/sfc/estimator/narx_state": "sfc_interfaces/msg/NarxState",
         "/sfc/mpc/diagnostics": "sfc_interfaces/msg/MpcDiagnostics"}


def _rings(directory) -> dict:
    return la.provision_keyrings(str(directory), roles=("plant", "estimator", "mpc", "recorder"))


def _signer(rings, role, sid):
    return la.LoopSigner.from_keyring(la.load_keyring(rings[role]), sid, rings[role])


def write_run(path, rings, attacked: bool, drop_outlet_step=None):
    """Six steps of outlet, NARX state (valid from step 0) and MPC diagnostics, signed by their
    producers. ``attacked``: after every genuine outlet a forged one of the same step with a third of
    its d90 (signer 'sfc_plant', random tag), the previous step's genuine outlet replayed and a
    forged diagnostics message; ``drop_outlet_step``: that step's genuine outlet lost (a forged one
    stands in its place)."""
    import numpy as np
    from rclpy.serialization import serialize_message

    from sfc_interfaces.msg import MpcDiagnostics, NarxState, OutletMeasurement

    plant, est, mpc = (_signer(rings, "plant", la.PLANT_ID), _signer(rings, "estimator", la.ESTIMATOR_ID),
                       _signer(rings, "mpc", la.MPC_ID))
    rng = np.random.default_rng(3)
    w = BagWriter(path, ament_prefixes=PREFIXES)
    for topic, type_name in TYPES.items():
        w.add_topic(topic, type_name)
    previous = None
    t_ns = 10**9
    for k, d90 in enumerate(D90_M):
        def outlet(d):
            m = OutletMeasurement(step=k, t_pm_k=316.0, t_tm_k=316.0, c_pm_kgkg=0.18, d10_m=2e-4, d50_m=3e-4,
                                  d90_m=d, particle_count=10)
            m.header.stamp.sec = 50 * k
            return m

        genuine = serialize_message(plant.sign_msg(la.OUTLET, outlet(d90)))
        if k != drop_outlet_step:
            w.write("/sfc/plant/outlet", genuine, t_ns)
        if attacked:
            forged = outlet(d90 / 3)
            forged.signer_id, forged.signer_sequence = la.PLANT_ID, plant.sequence + 1000
            forged.signer_tag = list(rng.bytes(32))
            w.write("/sfc/plant/outlet", serialize_message(forged), t_ns + 100)
            if previous is not None:
                w.write("/sfc/plant/outlet", previous, t_ns + 200)
        previous = genuine
        st = NarxState(step=k, lag=4, w_cryst=0.01, valid=True)
        st.header.stamp.sec = 50 * k
        w.write("/sfc/estimator/narx_state", serialize_message(est.sign_msg(la.NARX_STATE, st)), t_ns + 500)

        def diag(cost):
            d = MpcDiagnostics(step=k, model_kind="nn", success=True, status="x", solve_time_s=0.01, iterations=5,
                               cost=cost * 20, stage_cost=cost, n_scenarios=1, horizon=2, d90_max_m=LIMIT_M,
                               q_pm_m3s=1e-7, q_air_m3s=1e-7, q_tm_m3s=1e-5)
            d.header.stamp.sec = 50 * k
            return d

        w.write("/sfc/mpc/diagnostics", serialize_message(mpc.sign_msg(la.MPC_DIAGNOSTICS, diag(-4.0))), t_ns + 1000)
        if attacked:
            fake = diag(-40.0)
            fake.signer_id, fake.signer_sequence, fake.signer_tag = la.MPC_ID, mpc.sequence + 1000, [7] * 32
            w.write("/sfc/mpc/diagnostics", serialize_message(fake), t_ns + 1100)
        t_ns += 10**9
    w.close()
    return path


def _comparable(kpis: dict) -> dict:
    return {k: v for k, v in kpis.items() if k not in ("authenticated_samples", "refused_samples",
                                                       "refused_by_topic")}


def test_forged_samples_in_the_bag_change_no_kpi_read_through_the_ring(ros_available, tmp_path):
    from sfc_experiments.kpi import bag_kpis, summary_lines

    rings = _rings(tmp_path)
    clean = write_run(tmp_path / "clean", rings, attacked=False)
    attacked = write_run(tmp_path / "attacked", rings, attacked=True)
    truth = bag_kpis(clean)
    assert truth["violation_share"] == pytest.approx(2 / 6) and truth["avg_stage_cost"] == -4.0
    # as the bag is: the forged outlet is each step's last (a third of the d90: no violation) and
    # the forged diagnostics' cost is averaged in -- the rogue decides the KPIs
    fooled = bag_kpis(attacked)
    assert fooled["violation_share"] != truth["violation_share"] or fooled["avg_stage_cost"] != -4.0
    # through the run's recorder ring: the clean run's KPIs exactly, and what was left out
    k = bag_kpis(attacked, rings["recorder"])
    assert _comparable(k) == truth
    assert k["authenticated_samples"] is True
    assert k["refused_by_topic"] == {"/sfc/mpc/diagnostics": 6, "/sfc/plant/outlet": 6 + 5}
    assert k["refused_samples"] == 17
    assert any("17 sample(s) that do not verify left out" in line for line in summary_lines(k))
    # the clean bag through the ring: nothing left out
    k0 = bag_kpis(clean, rings["recorder"])
    assert _comparable(k0) == truth and k0["refused_samples"] == 0
    assert any("every producer's sample verified" in line for line in summary_lines(k0))


def test_a_forged_sample_does_not_fill_a_lost_step_read_through_the_ring(ros_available, tmp_path):
    from sfc_experiments.completeness import steps_in_bag

    rings = _rings(tmp_path)
    bag = write_run(tmp_path / "lost", rings, attacked=True, drop_outlet_step=3)
    as_is, _ = steps_in_bag(bag)
    assert 3 in as_is["outlet"]                       # the rogue's sample stands in for the lost one
    verified, _ = steps_in_bag(bag, rings["recorder"])
    assert verified["outlet"] == set(range(len(D90_M))) - {3}
    assert verified["narx_state"] == set(range(len(D90_M)))


def test_sfc_analyze_keyring(ros_available, tmp_path, capsys):
    from sfc_cli.analyze import main as analyze_main

    rings = _rings(tmp_path)
    bag = write_run(tmp_path / "attacked", rings, attacked=True)
    assert analyze_main([str(bag), "--out", str(tmp_path / "an"), "--no-figures", "--keyring", rings["recorder"]]) == 0
    out = capsys.readouterr().out
    assert "share of steps violating d90:      33.3 %" in out
    assert "17 sample(s) that do not verify left out" in out
    # a key ring that is not one: refused before anything is written, naming the file
    bad = tmp_path / "bad.keyring"
    bad.write_text("not a ring\n")
    os.chmod(bad, 0o600)
    with pytest.raises(SystemExit) as exc:
        analyze_main([str(bag), "--out", str(tmp_path / "an2"), "--keyring", str(bad)])
    assert exc.value.code == 2
    assert str(bad) in capsys.readouterr().err
    assert not (tmp_path / "an2").exists()
