"""The plant's checkpoint (sfc_plant.checkpoint) without processes: a plant loop that checkpoints
each step, "killed" after step K and resumed from its checkpoint by a new loop, publishes the same
outlets, particle counts and size distributions from step K on as a loop that ran uninterrupted
(measurement noise, misses and the command authority included); the answer to step K that the
new plant gets in its start-up (the controller's latched setpoint) is applied, the older history
skipped; a checkpoint whose write was cut off leaves the one before it; a bad file is refused with
one line."""
import numpy as np
import pytest
from test_plant_lockstep import FakeClock

from sfc_contract.units import M3S_PER_ML_MIN as ML
from sfc_plant import checkpoint as ck
from sfc_plant import lockstep as ls
from sfc_plant.config import PlantNodeConfig, build_runner, resume_runner

SEED = 4
FLOWS = [(20 * ML, 20 * ML, 600 * ML), (30 * ML, 15 * ML, 900 * ML), (25 * ML, 18 * ML, 700 * ML)]
MISSED = {3, 9, 27}      # steps the controller does not answer (lockstep misses: held)


@pytest.fixture(scope="module")
def steady_file(steady_states):
    return steady_states(SEED)


@pytest.fixture
def keys(tmp_path):
    from sfc_contract.authority import create_key_file

    return create_key_file(str(tmp_path / "deploy.key"))


def config(steady_file, keys, checkpoint_file):
    return PlantNodeConfig(initial_state=steady_file, seed=SEED, lockstep_timeout_s=2.0, startup_settle_s=0.0,
                           measurement_noise_std=(0.05, 0.05, 1e-5, 1e-6, 1e-6, 1e-6),
                           feed_schedule_times_s=[200.0], feed_schedule_w_cryst=[0.012],
                           authority_key_file=keys, checkpoint_file=str(checkpoint_file))


def signer(keys):
    from sfc_contract.authority import Signer, load_key

    return Signer(load_key(keys), "sfc_mpc_node", first_sequence=5000)


def answer(loop, mpc, step=None):
    r = loop.runner
    step = r.step if step is None else step
    q = FLOWS[step % len(FLOWS)]
    stamp_ns = int(round(r.t_s * 1e9)) if step == r.step else int(round((r.t_s - 50.0 * (r.step - step)) * 1e9))
    s = mpc.sign(step, stamp_ns, *q, "mpc")
    return ls.Setpoint(*q, source="mpc", step=step, stamp_s=stamp_ns * 1e-9, controller_id=s.controller_id,
                       sequence=s.sequence, auth_tag=s.auth_tag, stamp_ns=stamp_ns)


def drive(loop, clock, mpc, until_step, published):
    """Answer (or miss) each step up to ``until_step``, collecting the samples."""
    while loop.runner.step < until_step:
        k = loop.runner.step
        if k in MISSED:
            clock.t += 2.5
            acts = loop.on_timeout()
        else:
            acts = loop.on_setpoint(answer(loop, mpc))
        assert loop.runner.step == k + 1, acts
        published += [a for a in acts if isinstance(a, ls.PublishSample)]


def sample_record(a):
    return (a.step, a.t_s, a.y.tolist(), a.particle_count, a.psd_counts.tolist(), a.feed)


@pytest.mark.parametrize("kill_after,cut_snapshot", [
    (6, False),          # the first snapshot (step 0) and 6 step records replayed
    (30, False),         # the second snapshot (step 25) and 5 records
    (30, True),          # the second snapshot's write cut off: the first one and 30 records
])
def test_a_resumed_plant_publishes_what_the_uninterrupted_one_does(steady_file, keys, tmp_path, kill_after,
                                                                   cut_snapshot):
    KILL_AFTER, STEPS = kill_after, kill_after + 6
    def run(name, until):
        """A checkpointing plant loop driven to step ``until``: (cfg, loop, clock, signer, samples)."""
        cfg = config(steady_file, keys, tmp_path / name)
        clock = FakeClock()
        loop = ls.PlantLoop(cfg, build_runner(cfg), clock=clock)
        loop.checkpointer = ck.PlantCheckpointer(cfg.checkpoint_file)
        mpc = signer(keys)
        samples = [x for x in loop.on_startup_tick(0, 0) if isinstance(x, ls.PublishSample)]
        drive(loop, clock, mpc, until, samples)
        return cfg, loop, clock, mpc, samples

    _, a, _, _, ref = run("a.ckpt", STEPS)                             # the uninterrupted run
    cfg_b, b, clock_b, mpc_b, got = run("b.ckpt", KILL_AFTER)         # killed after step KILL_AFTER
    assert b.checkpointer.snapshots == 1 + KILL_AFTER // ck.SNAPSHOT_EVERY
    assert b.checkpointer.records == KILL_AFTER + 1
    if cut_snapshot:     # the kill came while the newest snapshot was written: its slot is empty
        f = b.checkpointer.file
        newest = max((0, 1), key=lambda i: ck._SLOT.unpack_from(f._mm, f._slot_offset(i))[0])
        ck._SLOT.pack_into(f._mm, f._slot_offset(newest), 0, 0)
    b.checkpointer.close()
    spent = dict(b.verifier.last_sequence)
    del b

    # the restarted plant: the checkpoint, the answer to step K (latched) and older history
    runner, meta = resume_runner(cfg_b)
    assert runner.step == KILL_AFTER
    c = ls.PlantLoop(cfg_b, runner, clock=clock_b)
    ck.restore_loop(c, meta)
    c.checkpointer = ck.PlantCheckpointer(cfg_b.checkpoint_file, resume=True)
    assert c.verifier.last_sequence == spent and spent   # the numbers accepted before the kill stay spent
    old = answer(c, mpc_b, step=KILL_AFTER - 1)
    latched = answer(c, mpc_b)
    assert c.on_setpoint(old) == [] and c.on_setpoint(latched) == []    # kept for the start-up's end
    acts = c.on_startup_tick(0, 0)
    again = [x for x in acts if isinstance(x, ls.PublishSample)]
    assert [x.step for x in again] == [KILL_AFTER, KILL_AFTER + 1]    # y_K again, then the answer applied
    assert sample_record(again[0]) == sample_record(got[-1])          # the same y_K as before the kill
    said = [x.text for x in acts if isinstance(x, ls.Log) and "resumed" in x.text]
    assert said and f"step {KILL_AFTER}" in said[0] and "1 older setpoints" in said[0]
    # and so does the one accepted now: a replay of it is refused
    replay = c.on_setpoint(latched)
    assert isinstance(replay[0], ls.RefuseSetpoint) and c.refusals["replayed_sequence"] == 1
    resumed = got + again[1:]
    drive(c, clock_b, mpc_b, STEPS, resumed)

    assert [sample_record(x) for x in resumed] == [sample_record(x) for x in ref]
    missed = len([k for k in MISSED if k < STEPS])
    assert (c.misses, c.accepted) == (a.misses, a.accepted) == (missed, STEPS - missed)
    assert c.runner.sim.get_state()["rng"] == a.runner.sim.get_state()["rng"]


def test_a_write_cut_off_leaves_the_previous_checkpoint(tmp_path):
    path = tmp_path / "c.ckpt"
    f = ck.CheckpointFile(str(path))
    f.write({"step": 1}, {"x": np.arange(5.0)})
    f.write({"step": 2}, {"x": np.arange(6.0)})
    meta, arrays = ck.read_checkpoint(str(path))
    assert meta == {"step": 2} and arrays["x"].tolist() == list(range(6))
    # the third write dies after marking its slot empty and copying half its payload
    base = f._slot_offset(0)          # slot 0 held step 1: the one the third write goes to
    ck._SLOT.pack_into(f._mm, base, 0, 0)
    f._buf[base + ck.SLOT_HEAD_BYTES:base + ck.SLOT_HEAD_BYTES + 40] = 0xAB
    meta, arrays = ck.read_checkpoint(str(path))
    assert meta == {"step": 2}
    # a payload beyond the slots grows the file, atomically, and the newest is read
    big = np.random.default_rng(0).random(300_000)
    f.write({"step": 3}, {"x": big})
    meta, arrays = ck.read_checkpoint(str(path))
    assert meta == {"step": 3} and np.array_equal(arrays["x"], big)
    f.write({"step": 4}, {"x": big[:10]})
    assert ck.read_checkpoint(str(path))[0] == {"step": 4}
    f.close()
    # a resumed plant continues the file: the checkpoint stays until the next one is whole
    g = ck.CheckpointFile(str(path), fresh=False)
    assert ck.read_checkpoint(str(path))[0] == {"step": 4}
    g.write({"step": 5}, {"x": big[:3]})
    assert ck.read_checkpoint(str(path))[0] == {"step": 5}
    g.close()


@pytest.mark.parametrize("content,problem", [
    (b"", "shorter than its header"),
    (b"x" * 5000, "not an sfc plant checkpoint"),
    (ck._HEADER.pack(ck.MAGIC, 1 << 20) + bytes(4096 - ck._HEADER.size), "no whole checkpoint"),
])
def test_a_file_without_a_checkpoint_is_refused_with_one_line(tmp_path, content, problem):
    path = tmp_path / "bad.ckpt"
    path.write_bytes(content)
    with pytest.raises(ck.CheckpointError, match=problem) as exc:
        ck.read_plant_checkpoint(str(path))
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def test_no_checkpoint_yet_is_a_fresh_start(steady_file, keys, tmp_path):
    cfg = config(steady_file, keys, tmp_path / "none.ckpt")
    assert resume_runner(cfg) is None
