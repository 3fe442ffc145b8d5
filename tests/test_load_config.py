"""TOML configuration files."""

import numpy as np
import pytest

import wfjax


def write(tmp_path, text):
    path = tmp_path / "cfg.toml"
    path.write_text(text)
    return path


def test_toml_mirrors_tune_config(tmp_path):
    path = write(
        tmp_path,
        """
optimizer = "ga"
seed = 3
generations = 40

[aca]
beta = 2.0

[ga]
encoding = "real"

[course]
preset = "custom"
polygon = [[0, 0], [300, 0], [300, 200], [0, 200]]

[sensor]
angles = [-1.5708, 0.0]
""",
    )
    cfg = wfjax.load_config(path)
    assert (cfg.optimizer, cfg.seed, cfg.generations, cfg.population) == ("ga", 3, 40, 50)
    assert cfg.aca.beta == 2.0 and cfg.aca.alpha == 1.0
    assert cfg.ga.encoding == "real"
    assert cfg.course.walls.shape == (4, 2, 2)
    assert cfg.sensor.angles == (-1.5708, 0.0)
    assert wfjax.TuneConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(
    "text,message",
    [
        ("populaton = 10", r"unknown key 'populaton'; did you mean 'population'\?"),
        ("[aca]\nalpah = 1", r"unknown key 'aca.alpah'; did you mean 'aca.alpha'\?"),
        ("[acca]\nalpha = 1", r"unknown key 'acca'; did you mean 'aca'\?"),
        ("[aca]\nalpha = -1", r"aca.alpha=-1 is invalid: must be a finite number in \[0.0, 100.0\]"),
        ("population = 'fifty'", "population='fifty' is invalid: must be an integer >= 2"),
        ("aca = 3", "aca=3 is invalid: must be a table"),
        ("seed = 1\nseed = = 2", r"TOML syntax error: .*line 2"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, text, message):
    with pytest.raises(ValueError, match=message):
        wfjax.load_config(write(tmp_path, text))


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="config file not found: nope.toml$"):
        wfjax.load_config("nope.toml")


def test_a_folder_or_a_device_is_not_a_config_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"config file not found: .* \(it is a folder\)"):
        wfjax.load_config(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"not found: /dev/null \(it is not a regular file\)"):
        wfjax.load_config("/dev/null")


def test_a_toml_file_with_a_byte_order_mark_loads(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes("\ufeffgenerations = 7\n".encode())  # as some editors save it
    assert wfjax.load_config(path).generations == 7


def test_scoring_zero_rows_returns_empty_arrays():
    assert wfjax.evaluate(np.zeros((0, 3)), wfjax.TuneConfig()).shape == (0,)
    assert wfjax.summarize(np.zeros((0, 3)), wfjax.TuneConfig()).fitness.shape == (0,)
