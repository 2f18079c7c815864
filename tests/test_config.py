"""One configuration story: config files, --set, validation with one-line errors, defaults and their sources."""

import dataclasses
import subprocess
import sys

import pytest

import flows  # noqa: F401  (registers [flows])
import runtime  # noqa: F401  (registers [query], [grasp], ...)
from abc_memory.config import (
    METHOD_STAGES,
    STAGES,
    check_sets,
    describe_stage,
    load_stage,
    make_config,
    parse_set,
    read_config_file,
    stage_class,
    to_dict,
    to_toml,
)
from abc_memory.contact.config import BuildConfig, config_hash
from abc_memory.errors import UserError


def test_set_values_are_read_as_toml_else_kept_as_strings():
    assert parse_set("clear_frame.window_after=8") == (["clear_frame", "window_after"], 8)
    assert parse_set("postprocess.radius_px=2.5")[1] == 2.5
    assert parse_set("skin.amodal_object_box=false")[1] is False
    assert parse_set("homography.feature=sift")[1] == "sift"
    assert parse_set('homography.feature="orb"')[1] == "orb"
    assert parse_set("events.contact_states=['portable_object']")[1] == ["portable_object"]
    for bad in ("seed", "=3", "a..b=1"):
        with pytest.raises(UserError, match="FIELD=VALUE"):
            parse_set(bad)


def test_overrides_apply_in_order_and_nest():
    cfg = load_stage("build", sets=["clear_frame.window_after=8", "build.seed=3", "seed=4",
                                    "query.top_k=2", "events.contact_states=['portable_object']"])
    assert cfg.clear_frame.window_after == 8 and cfg.seed == 4
    assert cfg.events.contact_states == ("portable_object",)  # a list in TOML, the dataclass's tuple
    assert cfg.clear_frame.window_before == BuildConfig().clear_frame.window_before
    assert load_stage("query", sets=["query.top_k=2", "seed=4"], primary=False).top_k == 2


def test_unknown_field_is_one_line_naming_the_valid_ones():
    with pytest.raises(UserError) as e:
        load_stage("build", sets=["clear_frame.nope=1"])
    msg = str(e.value)
    assert "\n" not in msg and "build.clear_frame.nope" in msg
    for f in dataclasses.fields(BuildConfig().clear_frame):
        assert f.name in msg
    with pytest.raises(UserError, match=r"unknown config field build\.nope; valid fields here: events, skin"):
        load_stage("build", sets=["nope=1"])


def test_wrong_type_names_the_field_and_the_value():
    with pytest.raises(UserError, match=r"build\.clear_frame\.window_after: .*integer.*'x'"):
        load_stage("build", sets=["clear_frame.window_after=x"])
    with pytest.raises(UserError, match=r"build\.events\.contact_states\[0\]"):
        load_stage("build", sets=["events.contact_states=[1, 2]"])
    with pytest.raises(UserError, match=r"build\.clear_frame: "):
        load_stage("build", sets=["clear_frame=3"])
    # the dataclass's own checks run last, as one line too
    with pytest.raises(UserError, match="homography.feature must be one of"):
        load_stage("build", sets=["homography.feature=surf"])


def test_a_set_for_a_stage_the_command_does_not_use_is_an_error():
    check_sets(["build.seed=1", "seed=2"], ["build"])
    with pytest.raises(UserError, match=r"does not use stage \[query\]"):
        check_sets(["query.top_k=3"], ["build", "flows"])


def test_toml_and_yaml_files(tmp_path):
    t = tmp_path / "c.toml"
    t.write_text("[build]\nseed = 2\n[build.clear_frame]\nwindow_after = 8\n[query]\ntop_k = 3\n")
    y = tmp_path / "c.yaml"
    y.write_text("build:\n  seed: 2\n  clear_frame:\n    window_after: 8\nquery:\n  top_k: 3\n")
    for f in (t, y):
        data = read_config_file(f)
        assert load_stage("build", file_data=data) == BuildConfig(seed=2).__class__(
            seed=2, clear_frame=dataclasses.replace(BuildConfig().clear_frame, window_after=8))
        assert load_stage("query", file_data=data).top_k == 3
    # --set wins over the file
    assert load_stage("build", config_file=t, sets=["seed=5"]).seed == 5


@pytest.mark.parametrize("text,suffix,match", [
    ("[build\n", ".toml", "not valid TOML"),
    ("[nope]\nx = 1\n", ".toml", r"unknown stage \[nope\]; the stages are build"),
    ("build = 3\n", ".toml", r"\[build\] must be a table"),
    ("build: [1, 2\n", ".yaml", "not valid YAML"),
    ("seed = 1\n", ".ini", "expected a .toml"),
])
def test_bad_config_files_are_one_line_naming_the_file(tmp_path, text, suffix, match):
    f = tmp_path / f"bad{suffix}"
    f.write_text(text)
    with pytest.raises(UserError, match=match) as e:
        read_config_file(f)
    assert str(f) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(UserError, match="cannot read config file"):
        read_config_file(tmp_path / "missing.toml")


def test_defaults_written_as_toml_read_back_to_the_defaults(tmp_path):
    f = tmp_path / "defaults.toml"
    f.write_text(to_toml({st: to_dict(stage_class(st)()) for st in STAGES}))
    data = read_config_file(f)
    for st in STAGES:
        assert load_stage(st, file_data=data) == stage_class(st)(), st


def test_every_field_has_a_source_and_paper_claims_name_real_fields():
    def walk(cls):
        yield cls
        hints = __import__("typing").get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(hints[f.name]):
                yield from walk(hints[f.name])

    sources = {"paper", "not the paper's", "paper: not given", "project"}
    for st in STAGES:
        rows = describe_stage(st)
        assert rows and all(r["source"] in sources for r in rows), st
        if st not in METHOD_STAGES:
            assert not any(r["source"] == "paper: not given" for r in rows)
        for cls in walk(stage_class(st)):
            names = {f.name for f in dataclasses.fields(cls)}
            for attr in ("PAPER", "DIFFERS"):
                assert set(getattr(cls, attr, {})) <= names, (cls.__name__, attr)
    by_field = {r["field"]: r for r in describe_stage("build")}
    assert by_field["postprocess.n_points"]["source"] == "paper" and by_field["postprocess.n_points"]["default"] == 5
    assert by_field["postprocess.radius_px"]["source"] == "paper"
    assert by_field["postprocess.part_coverage"]["source"] == "paper"
    assert by_field["clear_frame.sharpness_tolerance"]["source"] == "not the paper's"
    assert by_field["clear_frame.window_before"]["source"] == "paper: not given"


def test_make_config_of_a_partial_table_keeps_the_hash_of_the_defaults():
    assert config_hash(make_config(BuildConfig, {})) == config_hash(BuildConfig())
    assert config_hash(make_config(BuildConfig, {"seed": 1})) == config_hash(BuildConfig(seed=1))


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "robo_abc", *args], capture_output=True, text=True)


def test_config_defaults_command():
    r = _cli("config", "defaults", "--stage", "build", "--json")
    assert r.returncode == 0, r.stderr
    import json

    rows = json.loads(r.stdout)
    assert {r["field"] for r in rows} >= {"postprocess.n_points", "clear_frame.window_after", "seed"}
    r = _cli("config", "defaults", "--stage", "nope")
    assert r.returncode == 2 and "unknown config stage 'nope'; the stages are build" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_paper_config_sets_every_default_that_is_not_the_papers_to_the_papers_value():
    """Each ``DIFFERS`` field has a ``PAPER_VALUE``, and ``paper_config`` changes exactly those fields."""
    from abc_memory.config import paper_config

    for st in STAGES:
        default = stage_class(st)()
        paper = paper_config(default)
        rows = {r["field"]: r for r in describe_stage(st)}
        changed = set()
        for field in rows:
            obj_d, obj_p = default, paper
            for part in field.split("."):
                obj_d, obj_p = getattr(obj_d, part), getattr(obj_p, part)
            if obj_d != obj_p:
                changed.add(field)
        differs = {f for f, r in rows.items() if r["source"] == "not the paper's"}
        # a field said to differ whose default is the paper's value would be a wrong README row
        assert changed == differs, (st, changed ^ differs)
    build = paper_config(BuildConfig())
    assert not build.skin.occlusion_gate and not build.postprocess.object_support
    assert build.postprocess.part_coverage == 0 and build.homography.max_step == 1
    assert build.postprocess.n_points == 5 and build.postprocess.radius_px == 4.0  # the paper's own values stay


def test_paper_config_names_a_differs_field_without_a_paper_value():
    from typing import ClassVar

    from abc_memory.config import paper_config

    @dataclasses.dataclass(frozen=True)
    class Odd:
        DIFFERS: ClassVar[dict[str, str]] = {"x": "1: the paper's"}
        x: int = 2

    with pytest.raises(ValueError, match="Odd: no PAPER_VALUE for \\['x'\\]"):
        paper_config(Odd())
