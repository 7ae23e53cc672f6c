"""DistributedDataParallel training: 2 gloo processes on this CPU, started by torchrun.

A DDP run with the global batch of a one-process run follows the same steps: the same global
batches, the gradient of the same mean loss. With GroupNorm (no batch statistics), no dropout
and SGD (the paper's optimiser) the two differ only by the order of floating-point sums (the
gradients' all-reduce, the loss's reduction): after 3 epochs of the tiny model the weights agree
to about 3e-8 here; the tests allow 1e-5 absolute (5e-5 relative on losses and scores).

Adam(W) is left out of the element-wise check on purpose: a weight whose gradient is float noise
(a first-layer weight in front of GroupNorm, about 1e-9 here) takes an Adam step of about ``lr``
whichever way the noise points, so a few such weights differ by 4e-3 between the runs while the
losses still agree to 1e-8.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from test_train import TINY, _Stop, _stop_after

import eventpose
from eventpose.config import load_config
from eventpose.errors import InputError
from eventpose.runs.checkpoint import load_checkpoint
from eventpose.training.batches import GlobalBatchSampler, global_batches
from eventpose.training.distributed import ProcessGroup, environment_group
from eventpose.training.train import train

#: the tiny model without batch statistics or dropout: one process and two compute the same
EXACT = TINY + ['model.options.norm="group"', "model.options.dropout=0.0", 'optim.optimizer="sgd"', "optim.lr=0.05",
               "optim.epochs=3"]
ATOL = 1e-5
SRC = str(Path(eventpose.__file__).resolve().parents[1])

#: one process of a torchrun launch: train like test_train's runs, dying after a checkpoint
SCRIPT = """
import sys
from eventpose.config import load_config
from eventpose.io import read_sequence
from eventpose.training.train import train

data, out, stop, *overrides = sys.argv[1:]

class Stop(Exception):
    pass

def on_epoch(row):
    if row["epoch"] >= int(stop):
        raise Stop  # on every process, after rank 0 wrote the epoch's checkpoint: a kill
try:
    train(load_config(None, overrides), [read_sequence(data, use_cache=False)], out, progress=False,
          on_epoch=on_epoch)
except Stop:
    pass
"""


def _torchrun(*args: str, nproc: int = 2, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", ""), "OMP_NUM_THREADS": "1"}
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}", *args]
    # a generous limit: on a loaded machine a nice process may wait a minute to start
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def _assert_same_weights(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        diff = float((a[key].float() - b[key].float()).abs().max())
        assert diff <= ATOL, f"{key}: {diff:.3g}"


def _metrics(run: Path) -> list[dict]:
    return list(csv.DictReader(open(run / "metrics.csv")))


@pytest.mark.slow
def test_two_gloo_processes_match_one_and_resume_on_another_count(tiny_sequence, tmp_path):
    from eventpose.io import read_sequence, write_sequence

    data = write_sequence(tmp_path / "tiny", tiny_sequence)
    tiny_sequence = read_sequence(data, use_cache=False)  # as the processes read it (text rounds the stamps)
    config = load_config(None, EXACT)
    # one process: the whole run, and the same run killed after its first epoch
    train(config, [tiny_sequence], tmp_path / "one", progress=False)
    one = load_checkpoint(tmp_path / "one" / "checkpoints" / "last.pt")
    with pytest.raises(_Stop):
        train(config, [tiny_sequence], tmp_path / "one_to_two", progress=False, on_epoch=_stop_after(1))
    one_first = load_checkpoint(tmp_path / "one_to_two" / "checkpoints" / "last.pt")

    # two processes, killed after the first epoch: the same epoch as one process, one set of files
    script = tmp_path / "train_script.py"
    script.write_text(textwrap.dedent(SCRIPT))
    two = tmp_path / "two_to_one"
    done = _torchrun(str(script), str(data), str(two), "1", *EXACT, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    files = sorted(str(p.relative_to(two)) for p in two.rglob("*"))
    assert files == ["checkpoints", "checkpoints/best.pt", "checkpoints/last.pt", "config.toml", "metrics.csv",
                     "split.json"], files  # no lock left, no temporaries, nothing written twice
    assert [int(r["epoch"]) for r in _metrics(two)] == [1]
    two_first = load_checkpoint(two / "checkpoints" / "last.pt")
    assert two_first.epoch == 1 and two_first.world_size == 2 and len(two_first.rng_states) == 2
    assert two_first.config.world_size == 2 and "world_size = 2" in (two / "config.toml").read_text()
    assert two_first.config.optim.batch_size == 8  # the global batch, not the per-process one
    _assert_same_weights(one_first.model_state, two_first.model_state)
    assert two_first.scheduler_state["last_epoch"] == one_first.scheduler_state["last_epoch"]
    row_one, row_two = _metrics(tmp_path / "one")[0], _metrics(two)[0]
    for key in ("train_loss", "val_score", "val_median_position_m", "lr"):
        assert float(row_two[key]) == pytest.approx(float(row_one[key]), rel=5e-5), key

    # 2 -> 1: resumed by one process, it ends where the uninterrupted run ended
    result = train(config, [tiny_sequence], two, resume=True, progress=False)  # every key asked for again
    assert result["epoch"] == 3 and result["changes"] == ["world_size 2 -> 1"]
    resumed = load_checkpoint(two / "checkpoints" / "last.pt")
    assert resumed.world_size == 1 and "world_size = 1" in (two / "config.toml").read_text()
    _assert_same_weights(one.model_state, resumed.model_state)
    assert resumed.scheduler_state["last_epoch"] == one.scheduler_state["last_epoch"]
    assert [int(r["epoch"]) for r in _metrics(two)] == [1, 2, 3]

    # 1 -> 2: `torchrun -m eventpose train --resume` goes on with two processes
    run = tmp_path / "one_to_two"
    done = _torchrun("-m", "eventpose", "train", "--data", str(data), "--out", str(run), "--resume", "--no-progress",
                     "--no-cache", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("trained splstm-compact for 3 epochs") == 1  # rank 0 speaks, once
    assert done.stderr.count("resumed with world_size 1 -> 2") == 1
    resumed = load_checkpoint(run / "checkpoints" / "last.pt")
    assert resumed.world_size == 2
    _assert_same_weights(one.model_state, resumed.model_state)
    assert [int(r["epoch"]) for r in _metrics(run)] == [1, 2, 3]
    assert float(_metrics(run)[-1]["val_score"]) == pytest.approx(float(_metrics(tmp_path / "one")[-1]["val_score"]),
                                                                  rel=5e-5)


@pytest.mark.slow
def test_an_error_only_rank_0_sees_stops_every_process_with_one_line(tiny_sequence, tmp_path):
    from eventpose.io import write_sequence

    data = write_sequence(tmp_path / "tiny", tiny_sequence)
    run = tmp_path / "run"
    train(load_config(None, TINY + ["optim.epochs=1"]), [tiny_sequence], run, progress=False)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    # rank 0 alone looks at the folder (under its lock): the run there is refused on every rank
    done = _torchrun("-m", "eventpose", "train", "--data", str(data), "--out", str(run), "--no-progress", "--no-cache",
                     "--config", "baseline", *TINY, cwd=tmp_path)
    assert done.returncode != 0
    lines = [line for line in done.stderr.splitlines() if line.startswith("eventpose: error:")]
    assert len(lines) == 1 and "holds a run already" in lines[0], done.stderr[-3000:]
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


# ------------------------------------------------------------------------ no processes needed
@pytest.mark.parametrize("num, batch_size, world_size", [(40, 8, 2), (29, 8, 2), (21, 8, 3), (11, 4, 8), (2, 8, 4)])
def test_every_rank_reads_its_part_of_the_same_global_batches(num, batch_size, world_size):
    samplers = [GlobalBatchSampler(num, batch_size, seed=3, rank=r, world_size=world_size) for r in range(world_size)]
    for epoch in (1, 2):
        for s in samplers:
            s.set_epoch(epoch)
        expected = global_batches(num, batch_size, np.random.default_rng([3, epoch]))
        steps = [list(s) for s in samplers]
        assert all(len(per_rank) == len(expected) == len(samplers[0]) for per_rank in steps)
        for index, batch in enumerate(expected):
            parts = [per_rank[index] for per_rank in steps]
            real = [p.samples for p in parts if p.weight > 0]
            np.testing.assert_array_equal(np.concatenate(real), batch)  # the batch, split, each sample once
            assert sum(p.weight for p in parts) == pytest.approx(world_size)  # DDP's mean is the batch's mean
            for p in parts:
                if p.weight == 0:  # an empty part reads a stand-in sample that adds nothing
                    assert len(p.samples) == 1
                else:
                    assert p.weight == pytest.approx(len(p.samples) * world_size / len(batch))
        covered = np.concatenate(expected)
        assert len(covered) == len(set(covered.tolist())) and len(covered) >= num - 1  # a tail of one is skipped


def test_one_process_batches_do_not_depend_on_the_sampler():
    one = GlobalBatchSampler(29, 8, seed=0)
    one.set_epoch(4)
    batches = global_batches(29, 8, np.random.default_rng([0, 4]))
    for step, batch in zip(one, batches):
        assert step.weight == 1.0
        np.testing.assert_array_equal(step.samples, batch)


def test_torchrun_environment_is_read_and_checked():
    assert environment_group({}) == ProcessGroup(0, 1, 0)
    assert environment_group({"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1"}) == ProcessGroup(3, 4, 1)
    with pytest.raises(InputError, match="RANK must be a whole number"):
        environment_group({"RANK": "x", "WORLD_SIZE": "2"})
    with pytest.raises(InputError, match="do not fit together"):
        environment_group({"RANK": "2", "WORLD_SIZE": "2", "LOCAL_RANK": "0"})
    single = ProcessGroup()
    assert single.all_gather(5) == [5] and single.broadcast(5) == 5 and single.sum([1, 2]) == [1.0, 2.0]
    with pytest.raises(InputError, match="boom"):
        single.on_main(lambda: (_ for _ in ()).throw(InputError("boom")))


def test_gpu_options_on_a_cpu_are_clear_errors(tiny_sequence, tmp_path):
    from conftest import expect_input_error

    expect_input_error(lambda: train(load_config(None, TINY + ["compile=true"]), [tiny_sequence], tmp_path / "a",
                                     progress=False), "compile = true needs a CUDA device")
    expect_input_error(lambda: train(load_config(None, TINY + ["num_workers=-1"]), [tiny_sequence], tmp_path / "b",
                                     progress=False), "num_workers must be at least 0")
    # channels_last is a format of 4-d images: a point model's (B, C, N) batches are refused, before any step
    points = ["model.name=pep-tiny", "data.representation=points", "data.representation_options.num_points=256",
              "model.options.num_points=256", "optim.batch_size=8", "channels_last=true"]
    message = expect_input_error(lambda: train(load_config(None, points), [tiny_sequence], tmp_path / "c",
                                               progress=False), "channels_last = true is a memory format of images")
    assert "pep-tiny reads point sets" in message


def test_workers_and_channels_last_train_the_same_model(tiny_sequence, tmp_path):
    base = EXACT[:-1] + ["optim.epochs=1"]
    train(load_config(None, base), [tiny_sequence], tmp_path / "plain", progress=False)
    train(load_config(None, base + ["num_workers=2", "channels_last=true"]), [tiny_sequence], tmp_path / "workers",
          progress=False)
    a = load_checkpoint(tmp_path / "plain" / "checkpoints" / "last.pt").model_state
    b = load_checkpoint(tmp_path / "workers" / "checkpoints" / "last.pt").model_state
    _assert_same_weights(a, b)


@pytest.mark.slow
def test_two_processes_and_their_workers_read_one_set_of_shards(tiny_sequence, tmp_path):
    from eventpose.io import read_sequence, write_sequence

    data = write_sequence(tmp_path / "tiny", tiny_sequence)
    train(load_config(None, EXACT), [read_sequence(data, use_cache=False)], tmp_path / "one", progress=False)
    shards = tmp_path / "shards"
    done = _torchrun("-m", "eventpose", "train", "--data", str(data), "--out", str(tmp_path / "two"), "--no-progress",
                     "--no-cache", "--config", "baseline", *EXACT, "data.shards=true", f'data.shards_dir="{shards}"', "num_workers=1",
                     cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert len(list(Path(shards).glob("*.npy"))) == 1  # prepared once, by rank 0, read by both ranks' workers
    _assert_same_weights(load_checkpoint(tmp_path / "one" / "checkpoints" / "last.pt").model_state,
                         load_checkpoint(tmp_path / "two" / "checkpoints" / "last.pt").model_state)
    for a, b in zip(_metrics(tmp_path / "one"), _metrics(tmp_path / "two")):
        assert float(b["train_loss"]) == pytest.approx(float(a["train_loss"]), rel=5e-5)
