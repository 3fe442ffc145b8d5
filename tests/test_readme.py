"""The README's and docs' code blocks as pasted: Python blocks run in a fresh folder, TOML
blocks load as configs (a map block without its map file: everything else in it)."""

import re
import tomllib
from pathlib import Path

import pytest

import wfjax

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def blocks(language: str):
    for page in PAGES:
        for k, body in enumerate(re.findall(rf"```{language}\n(.*?)```", page.read_text(), re.S)):
            yield pytest.param(body, id=f"{page.name}-{k}")


@pytest.mark.parametrize("body", list(blocks("python")))
@pytest.mark.filterwarnings("ignore:wfjax.use_cpu_cores")  # the test's process started JAX already
def test_python_blocks_run_as_pasted(body, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(body, "README block", "exec"), {"__name__": "__readme__"})


@pytest.mark.parametrize("body", list(blocks("toml")))
def test_toml_blocks_are_configs(body):
    data = tomllib.loads(body)
    if "map" in data.get("course", {}):  # its map file is the user's: check the rest
        data = {**data, "course": {}}
    if "axes" in data or "base" in data:
        from wfjax import study

        study.study_from_dict(data)
    else:
        wfjax.TuneConfig.from_dict(data)


def test_relative_links_in_the_readme_and_docs_resolve():
    missing = [
        (page.name, target)
        for page in [*PAGES, ROOT / "CHANGELOG.md"]
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
        if not target.startswith(("http://", "https://")) and not (page.parent / target).exists()
    ]
    assert not missing
    assert len(re.findall(r"\]\(docs/", (ROOT / "README.md").read_text())) >= 8  # the check sees links
