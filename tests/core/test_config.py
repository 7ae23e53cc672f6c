"""The typed config: every key checked when it loads (file or command line), recipes by name."""

import dataclasses
import subprocess
import sys
import tomllib

import pytest
from conftest import expect_input_error

from eventpose.config import (
    LOSSES,
    OPTIMIZERS,
    TrainConfig,
    default_recipe,
    explicit_keys,
    list_recipes,
    load_config,
    resolve_config,
)
from eventpose.data.splits import SPLIT_KINDS


@pytest.mark.parametrize("override, key, shown", [
    ("optim.epochs=2.5", "optim.epochs must be an integer", "(2.5)"),
    ('optim.epochs="x"', "optim.epochs must be an integer", '("x")'),
    ("optim.epochs=true", "optim.epochs must be an integer", "(true)"),
    ("optim.epochs=0", "optim.epochs must be at least 1", "(0)"),
    ("optim.batch_size=0", "optim.batch_size must be at least 1", "(0)"),
    ("optim.lr=0", "optim.lr must be greater than 0", "(0.0)"),
    ('optim.lr="fast"', "optim.lr must be a number", '("fast")'),
    ("optim.weight_decay=-1", "optim.weight_decay must be at least 0", "(-1.0)"),
    ('data.max_gap_s="abc"', "data.max_gap_s must be a number or left out", '("abc")'),
    ("data.max_gap_s=true", "data.max_gap_s must be a number or left out", "(true)"),
    ("data.fraction=0", "data.fraction must be greater than 0", "(0.0)"),
    ("data.fraction=1.5", "data.fraction must be at most 1", "(1.5)"),
    ("data.train_fraction=1", "data.train_fraction must be less than 1", "(1.0)"),
    ("data.train_stride=0", "data.train_stride must be at least 1", "(0)"),
    ("data.max_train_images=2.5", "data.max_train_images must be an integer or left out", "(2.5)"),
    ("data.shards=1", "data.shards must be true or false", "(1)"),
    ('threads="x"', "threads must be an integer or left out", '("x")'),
    ("threads=0", "threads must be at least 1", "(0)"),
    ("num_workers=-1", "num_workers must be at least 0", "(-1)"),
    ("eval_every=0", "eval_every must be at least 1", "(0)"),
    ("seed=-1", "seed must be at least 0", "(-1)"),
    ('split="novle"', "split must be one of random, novel", '("novle")'),
    ('optim.optimizer="adam"', "optim.optimizer must be one of adamw, sgd", '("adam")'),
    ('optim.schedule="step"', "optim.schedule must be one of onecycle, cosine, constant", '("step")'),
    ('loss.name="mse"', "loss.name must be one of paper, beta, learned", '("mse")'),
    ("loss.beta=0", "loss.beta must be greater than 0", "(0.0)"),
    ('data.representation="image"', "data.representation must be one of", '("image")'),
    ("data.augment.drop_max=1.5", "data.augment.drop_max must be in [0, 1)", "(1.5)"),
    ('data.augment.hot_pixels="2"', "data.augment.hot_pixels must be an integer", '("2")'),
    ("data.augment.noise_events=[5]", "data.augment.noise_events must be a number, or a [low, high] pair of numbers",
     "([5])"),
    ("data.augment.noise_events=[40, 5]", "data.augment.noise_events must be a number >= 0, or a [low, high] pair",
     "([40.0, 5.0])"),
    ("data.augment.hot_pixels=[0, 2.5]", "data.augment.hot_pixels must be an integer", "(2.5)"),
    ("model.options=3", "model.options must be a table", "(3)"),
])
def test_a_bad_override_names_the_command_line_and_the_key(override, key, shown):
    text = expect_input_error(lambda: load_config(None, [override]), "command line: ", key, shown)
    assert text.startswith("command line: ")


@pytest.mark.parametrize("key", ["zzz", "data.zzz", "optim.zzz", "loss.zzz", "model.zzz", "data.augment.zzz"])
def test_an_unknown_key_is_refused_in_every_section(key):
    section = key.rpartition(".")[0]
    expect_input_error(lambda: load_config(None, [f"{key}=1"]), f"unknown config key '{key}'",
                       f"known [{section}]" if section else "known at the top")


def test_representation_options_are_the_representations_keywords():
    assert load_config(None, ['data.representation="voxel"', "data.representation_options.num_bins=3"]) \
        .data.representation_options == {"num_bins": 3}
    expect_input_error(lambda: load_config(None, ["data.representation_options.num_bins=3"]),
                       "data.representation_options.num_bins", "'polarity' representation", "known: none")


def test_a_bad_value_in_a_file_names_the_file_and_the_key(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('split = "random"\n\n[optim]\nepochs = 2.5\n')
    expect_input_error(lambda: load_config(path), f"{path}: optim.epochs must be an integer (2.5)")
    # the file's own mistake names the file even with overrides beside it
    expect_input_error(lambda: load_config(path, ["seed=1"]), f"{path}: optim.epochs")
    path.write_text("[optim]\nepochs = 3\n")
    assert load_config(path, ["optim.epochs=5"]).optim.epochs == 5
    path.write_text("[optim\n")
    expect_input_error(lambda: load_config(path), str(path), "not valid TOML")


def test_the_right_types_load_and_an_int_is_a_float():
    config = load_config(None, ["optim.lr=1", "data.max_gap_s=0.05", "threads=2", "loss.beta=500", "amp=true"])
    assert config.optim.lr == 1.0 and isinstance(config.optim.lr, float) and isinstance(config.loss.beta, float)
    assert (config.data.max_gap_s, config.threads, config.amp) == (0.05, 2, True)
    # None is "left out": what a recorded config holds for an optional key
    assert TrainConfig.from_dict({"threads": None, "loss": {"beta": None}}).threads is None
    expect_input_error(lambda: TrainConfig.from_dict({"optim": {"epochs": None}}, source="ckpt"),
                       "ckpt: optim.epochs must be an integer")


def test_a_ranged_augmentation_loads_saves_and_loads_back(tmp_path):
    from eventpose.config import save_config
    from eventpose.data.augment import Augmentation

    config = load_config("novel", ["data.augment.noise_events=[5, 60.5]", "data.augment.hot_pixels=[0, 4]"])
    assert config.data.augment["noise_events"] == [5, 60.5] and config.data.augment["hot_pixels"] == [0, 4]
    aug = Augmentation.from_dict(config.data.augment)
    assert (aug.noise_events, aug.hot_pixels, aug.drop_max) == ((5, 60.5), (0, 4), 0.5)
    save_config(config, tmp_path / "config.toml")
    assert "noise_events = [5, 60.5]" in (tmp_path / "config.toml").read_text()
    assert load_config(tmp_path / "config.toml") == config
    # the shipped novel recipe draws its strengths from the ranges chosen on the dev suite
    shipped = Augmentation.from_dict(load_config("novel").data.augment)
    assert (shipped.noise_events, shipped.hot_pixels) == ((0.0, 80.0), (0, 6))


def test_a_config_round_trips_through_its_dict():
    for recipe in list_recipes():
        config = load_config(recipe.name)
        assert TrainConfig.from_dict(config.to_dict()) == config


def test_the_choices_are_the_trainings_own():
    from eventpose.training.losses import LOSSES as BUILT

    assert set(LOSSES) == set(BUILT) and SPLIT_KINDS == ("random", "novel") and OPTIMIZERS == ("adamw", "sgd")


def test_the_recipes_are_listed_with_a_one_line_rationale():
    recipes = {r.name: r for r in list_recipes()}
    assert set(recipes) == {"random", "novel", "points", "points-novel", "paper", "baseline"}
    for recipe in recipes.values():
        assert recipe.path.is_file() and recipe.path.name == f"{recipe.name}.toml"
        assert recipe.summary and "\n" not in recipe.summary and not recipe.summary.startswith("#")
        text = recipe.path.read_text()
        comments = [line for line in text.splitlines() if line.startswith("#")]
        assert len(comments) <= 12, f"{recipe.name}: a rationale, not a lab notebook ({len(comments)} lines)"
        tomllib.loads(text)


def test_a_recipe_loads_by_name_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = load_config("novel", ["optim.epochs=2"])
    assert (config.split, config.optim.epochs, config.loss.name) == ("novel", 2, "learned")
    assert load_config("paper").optim.optimizer == "sgd"
    assert explicit_keys("novel", ["seed=1"])[:2] == ["data.augment.drop_max", "data.augment.duration_jitter"]
    # a file of that name in the folder is a path, and wins
    (tmp_path / "novel").write_text("[optim]\nepochs = 7\n")
    assert load_config("novel").optim.epochs == 7


def test_an_unknown_recipe_lists_the_known_ones(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    expect_input_error(lambda: load_config("nvel"), "no recipe 'nvel'", "baseline, novel, paper, points-novel, points, random")
    expect_input_error(lambda: resolve_config("configs/novel.toml"), "configs/novel.toml: no such config file",
                       "given by name")


def test_one_function_chooses_the_default_recipe():
    assert [default_recipe(m, "random") for m in ("splstm-compact", "posenet-compact", "pep-tiny", "splstm-vgg16",
                                                  "posenet")] == ["random", "random", "points", "paper", "baseline"]
    assert [default_recipe(m, "novel") for m in ("splstm-compact", "pep-compact", "splstm-vgg16")] == \
        ["novel", "points-novel", "paper"]
    assert default_recipe() == "random" and default_recipe(split="novel") == "novel"
    expect_input_error(lambda: default_recipe("splstm-compact", "novle"), "split must be one of")


def test_the_built_in_defaults_are_the_baseline_recipe():
    """What a config file changes is what differs from the PoseNets' recipe, one config."""
    assert load_config(None) == load_config("baseline")


def test_every_image_model_trains_with_its_default_recipe_as_shipped():
    """Each default recipe builds its model: the PoseNets take neither branches nor count windows'
    compact options (train --model posenet --split novel used to fail on model.options.branches)."""
    from eventpose.training.train import check_model

    for model in ("splstm-compact", "posenet-compact", "retrieval-compact", "posenet", "bayesian-posenet",
                  "pep-compact", "splstm-vgg16"):
        for split in SPLIT_KINDS:
            check_model(load_config(default_recipe(model, split), [f'model.name="{model}"', f'split="{split}"']))


def test_reproduce_takes_the_default_recipe_of_each_split(tmp_path, monkeypatch):
    from eventpose.workflows import reproduce as module

    class Planned(Exception):
        pass

    seen = []

    def record(runs, **kwargs):
        seen.extend(runs)
        raise Planned

    monkeypatch.setattr(module, "train_runs", record)
    for name in ("shapes_rotation", "shapes_6dof"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "events.txt").write_text("")
    for model, expected in (("splstm-vgg16", {"random": "paper", "novel": "paper"}),
                            ("pep-tiny", {"random": "points", "novel": "points-novel"})):
        seen.clear()
        with pytest.raises(Planned):
            module.reproduce(tmp_path, model, tmp_path / "out", progress=False)
        assert {t.config["split"] for t in seen} == {"random", "novel"}
        for task in seen:
            recipe = load_config(expected[task.config["split"]], [f'model.name="{model}"',
                                                                  f'split="{task.config["split"]}"'])
            assert task.config == recipe.to_dict()


def test_a_bad_model_is_refused_before_any_data_is_read():
    from eventpose.training.train import check_model

    expect_input_error(lambda: check_model(load_config(None, ['model.name="nope"']), source="command line"),
                       "command line: model.name: unknown model 'nope'")
    expect_input_error(lambda: check_model(load_config("novel", ["model.options.zzz=1"])),
                       "model.options", "zzz")
    check_model(load_config("points-novel"))


def test_a_config_made_in_code_is_checked_by_train(tmp_path):
    from eventpose.training.train import train

    config = dataclasses.replace(TrainConfig(), optim=dataclasses.replace(TrainConfig().optim, optimizer="adam"))
    expect_input_error(lambda: train(config, [], tmp_path / "run", progress=False), "optim.optimizer")
    assert not (tmp_path / "run").exists()


def test_loading_a_config_does_not_import_torch():
    code = "import sys, eventpose.config as c; c.load_config('novel'); c.list_recipes(); print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
