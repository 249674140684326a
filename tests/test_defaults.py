"""One source for every default: the settings dataclasses' defaults are ``config/config.yaml``'s values.

A key left out of a user's config takes the dataclass default, so the two must agree: every value in
``config/config.yaml`` equals its dataclass default unless its line says ``not the default`` and why;
every dataclass field appears in ``config/config.yaml`` (it documents them all); every ``default:`` in
the config schema equals the dataclass default; ``config/paper.yaml`` names only existing fields.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import yaml

from conftest import ROOT
from gsrealblur.analysis.pose_benchmark import BenchmarkSettings
from gsrealblur.bpr.kernel import BlurMeasureSettings
from gsrealblur.bpr.settings import BPRSettings
from gsrealblur.capture.check import CheckSettings
from gsrealblur.capture.demo import DemoSettings
from gsrealblur.capture.frames import ExtractSettings
from gsrealblur.curate.filter import FilterSettings
from gsrealblur.curate.splits import PackSettings
from gsrealblur.curate.score import ScoreSettings
from gsrealblur.deblur.bank_rule import DynamicBankSettings
from gsrealblur.deblur.blur_stats import BlurStatsSettings
from gsrealblur.deblur.demo_pairs import DemoDynamicSettings
from gsrealblur.deblur.evaluate import EvaluateSettings
from gsrealblur.deblur.settings import TrainDeblurSettings
from gsrealblur.sfm.reconstruct import SfMSettings
from gsrealblur.sfm.register import RegisterSettings
from gsrealblur.splat.trainer import TrainSettings

SECTIONS = {
    "demo": DemoSettings, "extract": ExtractSettings, "check_capture": CheckSettings, "reconstruct": SfMSettings,
    "estimate_pose": RegisterSettings, "train_3dgs": TrainSettings, "refine_bpr": BPRSettings, "score": ScoreSettings,
    "filter": FilterSettings, "pack": PackSettings, "dynamic_bank": DynamicBankSettings, "demo_dynamic": DemoDynamicSettings, "train_deblur": TrainDeblurSettings,
    "evaluate": EvaluateSettings, "blur_stats": BlurStatsSettings, "blur_kernel": BlurMeasureSettings, "pose_benchmark": BenchmarkSettings,
}
WORKFLOW_ONLY = {"num_threads"}  # read by the rules (threads:), not by the stage's settings
MARKER = "not the default"


def _plain(value):
    """Dataclasses as dicts, tuples as lists: what YAML can hold."""
    if dataclasses.is_dataclass(value):
        return {k: _plain(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-12)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def _key_lines(path) -> dict[str, int]:
    """'section.key.sub' -> the 0-based line of that key in the YAML file (its comment is on that line)."""
    out: dict[str, int] = {}

    def walk(node, prefix):
        if isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                name = f"{prefix}{key.value}"
                out[name] = key.start_mark.line
                walk(value, name + ".")

    walk(yaml.compose(path.read_text()), "")
    return out


def drift(path, sections=SECTIONS) -> list[str]:
    """Every disagreement between the YAML file at ``path`` and the dataclass defaults, one line each."""
    config = yaml.safe_load(path.read_text())
    text, lines = path.read_text().splitlines(), _key_lines(path)
    problems = []

    def compare(defaults, values: dict, prefix: str):
        cls = type(defaults)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for key in sorted(set(fields) - set(values)):
            problems.append(f"{prefix}{key}: a field of {cls.__name__} that {path.name} does not list")
        for key, value in values.items():
            name = f"{prefix}{key}"
            if key not in fields:
                if key not in WORKFLOW_ONLY:
                    problems.append(f"{name}: in {path.name} but not a field of {cls.__name__}")
                continue
            default = getattr(defaults, key)
            if dataclasses.is_dataclass(default) and isinstance(value, dict):
                compare(default, value, name + ".")
            elif not _same(_plain(default), value) and MARKER not in text[lines[name]]:
                problems.append(f"{name}: {path.name} has {value!r}, {cls.__name__} defaults to {_plain(default)!r} "
                                f"(change one, or say '{MARKER}' and why on the line)")

    for section, cls in sections.items():
        compare(cls(), config.get(section) or {}, f"{section}.")
    return problems


def test_config_yaml_values_are_the_dataclass_defaults():
    assert drift(ROOT / "config" / "config.yaml") == []


def test_drift_is_caught(tmp_path):
    """The check itself: a changed value, a missing key and an unknown key are each reported; a marked one is not."""
    shipped = (ROOT / "config" / "config.yaml").read_text()
    changed = shipped.replace("  iterations: 30                #", "  iterations: 31                #", 1)
    assert changed != shipped
    (tmp_path / "a.yaml").write_text(changed)
    assert drift(tmp_path / "a.yaml") == [
        "refine_bpr.iterations: a.yaml has 31, BPRSettings defaults to 30 (change one, or say 'not the default' and why on the line)"]
    (tmp_path / "b.yaml").write_text(changed.replace("  iterations: 31                #", f"  iterations: 31                # {MARKER}: why", 1))
    assert drift(tmp_path / "b.yaml") == []
    (tmp_path / "c.yaml").write_text(shipped.replace("  colour_fit_downsample: 4 ", "  colour_fit_downsampl: 4 ", 1))
    assert sorted(drift(tmp_path / "c.yaml")) == [
        "refine_bpr.colour_fit_downsampl: in c.yaml but not a field of BPRSettings",
        "refine_bpr.colour_fit_downsample: a field of BPRSettings that c.yaml does not list"]


def test_schema_defaults_are_the_dataclass_defaults():
    schema = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())["properties"]
    checked, problems = 0, []

    def walk(defaults, props: dict, prefix: str):
        nonlocal checked
        cls = type(defaults)
        for key, prop in props.items():
            if key not in cls.__dataclass_fields__:
                continue
            default = getattr(defaults, key)
            if dataclasses.is_dataclass(default) and "properties" in prop:
                walk(default, prop["properties"], f"{prefix}{key}.")
            elif "default" in prop:
                checked += 1
                if not _same(_plain(default), prop["default"]):
                    problems.append(f"{prefix}{key}: schema default {prop['default']!r}, {cls.__name__} {_plain(default)!r}")

    for section, cls in SECTIONS.items():
        walk(cls(), schema[section].get("properties", {}), f"{section}.")
    assert problems == [] and checked > 0


@pytest.mark.parametrize("profile", ["paper.yaml"])
def test_profiles_name_only_existing_fields(profile):
    """A profile overrides values; every key it names must exist (its values may differ: that is its point)."""
    path = ROOT / "config" / profile
    unknown = [p for p in drift(path) if "not a field" in p]
    assert unknown == []
