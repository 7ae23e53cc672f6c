import pytest
"""End to end: simulate a tiny sequence, train a few steps, evaluate, plots written."""

import json

from eventpose.cli import main
from eventpose.workflows.reproduce import plan_experiments


@pytest.mark.slow
def test_demo_end_to_end_tiny(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out), "--duration", "0.6", "--no-progress", "optim.epochs=1",
                 "model.options.channels=[8, 8, 8, 16, 16]", "model.options.hidden_size=16"])
    assert code == 0
    captured = capsys.readouterr()
    printed = captured.out
    # the caller's epochs win over the demo's budget, and the message says the recipe's own
    assert "(novel split, 1 epochs: the demo's budget, the recipe trains 16)" in captured.err
    assert "median error on the last 30 % (the novel split)" in printed and "Average" in printed
    for row in ("mean pose (floor)", "nearest image (floor)", "oracle nearest pose (oracle: reads test labels)",
                "of the mean-pose-to-oracle gap"):
        assert row in printed, row
    results = json.loads((out / "run" / "eval" / "results.json").read_text())
    assert results["model"] == "splstm-compact" and results["split"] == "novel"

    # without the caller's epochs the demo trains its budget of the novel recipe, not the recipe's 16
    from eventpose.config import load_config
    from eventpose.workflows.demo import DEMO_OVERRIDES
    assert load_config("novel", list(DEMO_OVERRIDES)).optim.epochs == 4 < load_config("novel").optim.epochs
    assert results["sequences"][0]["num_test"] > 0 and set(results["floors"]) >= {"mean pose", "oracle nearest pose"}
    for plot in ("errors_boxplot.png", "robustness.png", "shapes_rotation_trajectory.png"):
        assert (out / "run" / "eval" / plot).stat().st_size > 1000
    # a second run reuses the simulated sequence
    assert main(["demo", "--out", str(out), "--duration", "0.6", "--no-progress", "optim.epochs=1",
                 "model.options.channels=[8, 8, 8, 16, 16]", "model.options.hidden_size=16"]) == 0
    assert "reusing" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_plans_only_what_is_there(tmp_path):
    from eventpose.simulate import simulate_suite

    simulate_suite(tmp_path, duration_s=0.3, seed=0, names=["shapes_rotation", "shapes_6dof"])
    plan = plan_experiments(tmp_path)
    assert [(e.split, e.name) for e in plan] == [("random", "shapes_rotation"), ("novel", "shapes_rotation"),
                                                 ("novel", "shapes_6dof")]


@pytest.mark.slow
def test_reproduce_quick_end_to_end(tmp_path, capsys):
    from eventpose.simulate import simulate_suite

    simulate_suite(tmp_path / "data", duration_s=0.6, seed=0, names=["shapes_rotation"])
    code = main(["reproduce", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "out"), "--quick",
                 "--no-progress", "optim.epochs=1", "model.options.channels=[8, 8, 8, 16, 16]",
                 "model.options.hidden_size=16"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "Table I" in printed and "Table II" in printed
    for split in ("random", "novel"):
        results = json.loads((tmp_path / "out" / f"table_{split}" / "results.json").read_text())
        assert [s["name"] for s in results["sequences"]] == ["shapes_rotation"]


@pytest.mark.slow
def test_reproduce_trains_its_runs_in_worker_processes_as_one_after_the_other(tiny_sequence, tmp_path):
    import torch
    from test_distributed import EXACT

    from eventpose.config import load_config
    from eventpose.io import write_sequence
    from eventpose.runs.checkpoint import load_checkpoint
    from eventpose.workflows.reproduce import RunTask, train_runs

    data = write_sequence(tmp_path / "tiny", tiny_sequence)
    configs = [load_config(None, EXACT + ["optim.epochs=1", f"seed={seed}"]).to_dict() for seed in (0, 1)]
    for jobs in (1, 2):
        said = []
        train_runs([RunTask(data, c, tmp_path / f"jobs{jobs}" / str(i)) for i, c in enumerate(configs)], jobs=jobs,
                   progress=False, say=said.append)
        assert jobs == 1 or said[0] == "training 2 runs in 2 worker processes"
    for i in (0, 1):
        a, b = (load_checkpoint(tmp_path / f"jobs{jobs}" / str(i) / "checkpoints" / "last.pt") for jobs in (1, 2))
        assert a.config.seed == i and b.epoch == 1
        for key, value in a.model_state.items():
            torch.testing.assert_close(b.model_state[key], value, rtol=0, atol=1e-5)


@pytest.mark.slow
def test_a_reproduce_worker_on_cuda_makes_its_own_gpu_the_current_one(tiny_sequence, tmp_path, monkeypatch):
    """Worker 3 of ``reproduce --jobs`` on a machine with 2 GPUs trains on cuda:1 and makes it the
    process's current GPU before anything reaches CUDA (pinned memory and new tensors then go to
    it, not to GPU 0). torch.cuda stubbed; the training stops where the model would be built."""
    import torch

    from eventpose.config import load_config
    from eventpose.io import write_sequence
    from eventpose.training import train as training
    from eventpose.workflows import reproduce

    chosen = []

    class Built(Exception):
        pass

    def build_model(config, channels):
        raise Built(config.device)

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "set_device", chosen.append)
    monkeypatch.setattr(torch.backends.cudnn, "benchmark", torch.backends.cudnn.benchmark)  # undone afterwards
    monkeypatch.setattr(training, "build_model", build_model)
    monkeypatch.setattr(reproduce, "_worker_slot", 3)
    task = reproduce.RunTask(write_sequence(tmp_path / "tiny", tiny_sequence),
                             load_config(None, ["device=cuda"]).to_dict(), tmp_path / "run")
    with pytest.raises(Built, match="cuda:1"):
        reproduce._train_run(task, False)
    assert chosen == [torch.device("cuda", 1)]
