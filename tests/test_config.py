"""Track configuration: TOML + overrides, validation errors naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from spinemocap.config import FrameRange, read_config_file, resolve_config
from spinemocap.errors import ConfigError


def test_file_values_and_overrides(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('mrf = "pbp"\njobs = 2\n[frames]\nstart = 5\nstop = 50\n[solver_options]\ntime_limit_s = 0.5\n')
    config = resolve_config(read_config_file(path), {"jobs": 1, "solver": None}, source=str(path))
    assert config.mrf == "pbp" and config.jobs == 1 and config.solver == "highs"
    assert list(config.frames.indices(20)) == list(range(5, 20))
    assert config.solver_options == {"time_limit_s": 0.5}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("jobs = 0", "jobs: Input should be greater than or equal to 1"),
        ("colour = 'red'", "colour: Extra inputs are not permitted"),
        ("[frames]\nstart = 9\nstop = 3", "stop (3) must be greater than start (9)"),
        ("up_axis = 'w'", "up_axis: String should match pattern"),
        ("temporal = 'maybe'", "temporal: Input should be a valid boolean"),
    ],
)
def test_bad_values_name_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        resolve_config(read_config_file(path), source=str(path))
    assert message in str(info.value)
    assert str(path) in str(info.value)


def test_not_toml(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("jobs = = 2")
    with pytest.raises(ConfigError, match=r"c\.toml: not valid TOML"):
        read_config_file(path)


@pytest.mark.parametrize(("text", "want"), [("3:10:2", (3, 10, 2)), (":5", (0, 5, 1)), ("7", (7, 8, 1)),
                                            ("4:", (4, None, 1))])
def test_frame_range_parse(text: str, want: tuple[int, int | None, int]) -> None:
    r = FrameRange.parse(text)
    assert (r.start, r.stop, r.step) == want


@pytest.mark.parametrize("text", ["a:b", "5:2", "1:2:3:4", "1:2:0"])
def test_frame_range_errors(text: str) -> None:
    with pytest.raises(ConfigError, match="expected START:STOP"):
        FrameRange.parse(text)
