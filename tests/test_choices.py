"""Each choice list is defined once (labflow.choices) and the library, recipes and CLI help use it."""

from __future__ import annotations

import typing
from typing import get_args

import pytest
import typer

from labflow import choices
from labflow.cli import app
from labflow.validate import choices_text


def test_the_library_implements_exactly_the_listed_choices():
    from labflow.afm.level import STEPS, RowAlign, ZeroReference
    from labflow.afm.register import MOTIONS
    from labflow.handoff.package import FORMATS
    from labflow.litho.registry import MODELS
    from labflow.litho.train_config import TrainConfig

    assert list(STEPS) == list(get_args(choices.LevelStepName))
    assert set(MODELS) == set(get_args(choices.LithoModelName))
    assert set(MOTIONS) == set(get_args(choices.Motion))
    assert FORMATS == get_args(choices.ExportFormat)
    hints = typing.get_type_hints(TrainConfig)
    assert hints["loss"] is choices.TrainLoss and hints["augment"] is choices.Augment
    assert typing.get_type_hints(RowAlign)["method"] is choices.RowAlignMethod
    assert typing.get_type_hints(ZeroReference)["method"] is choices.ZeroReferenceMethod


@pytest.mark.parametrize("recipe, field, choice", [
    ("litho.train", "model", choices.LithoModelName),
    ("litho.train", "loss", choices.TrainLoss),
    ("litho.train", "augment", choices.Augment),
    ("afm.register", "motion", choices.Motion),
    ("calibrate.material", "model", choices.MaterialModel),
    ("design.hologram", "method", choices.HologramMethod),
    ("layout.import", "polarity", choices.Polarity),
    ("handoff.export", "formats", tuple[choices.ExportFormat, ...]),
    ("capture.ingest", "role", choices.CaptureRole),
])
def test_recipes_type_their_choices_with_the_one_list(recipe, field, choice):
    from labflow.recipes._runtime.registry import load_recipe

    assert typing.get_type_hints(load_recipe(recipe).Params)[field] == choice


def _command(path: str):
    command = typer.main.get_command(app)
    for name in path.split():
        command = command.commands[name]
    return command


def _help(path: str, option: str) -> str:
    (param,) = [p for p in _command(path).params if option in p.opts]
    return param.help


@pytest.mark.parametrize("path, option, choice", [
    ("litho train", "--model", choices.LithoModelName),
    ("afm level", "--step", choices.LevelStepName),
    ("afm register", "--motion", choices.Motion),
    ("calibrate material", "--model", choices.MaterialModel),
    ("design hologram", "--method", choices.HologramMethod),
    ("layout import", "--polarity", choices.Polarity),
    ("handoff export", "--format", choices.ExportFormat),
    ("capture ingest", "--as", choices.CaptureReference),
])
def test_cli_help_lists_the_same_choices(path, option, choice):
    assert choices_text(choice) in _help(path, option)


def test_a_capture_role_is_the_psf_or_a_reference():
    assert get_args(choices.CaptureRole) == ("psf", *get_args(choices.CaptureReference))


def test_cli_help_lists_the_training_and_levelling_sub_choices():
    epilog = _command("litho train").epilog
    assert f"loss = {choices_text(choices.TrainLoss)}" in epilog
    assert f"augment = {choices_text(choices.Augment)}" in epilog
    step = _help("afm level", "--step")
    for method in (choices.RowAlignMethod, choices.ZeroReferenceMethod):
        assert "|".join(get_args(method)) in step
