"""The front door: README.md, the documentation site (MkDocs, built with warnings as errors), and the numbers it quotes.

A number quoted in README.md or docs/ from a measurement carries its source in an HTML
comment right after it (invisible on the page):

- ``62.7 s<!-- example: reach/time_below_1cm_s -->``: the key of ``numbers.json`` written by
  ``examples/reach.py`` (run by the ``example_runs`` fixture);
- ``5.99 s<!-- bench: batch/wall_s/median -->``: a path into ``bench/results/bench.json``
  (a list there is taken by its median), optionally ``, scale 1e-6`` (bytes -> MB).

Each must agree with its source within 10 %.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BENCH = ROOT / "bench" / "results" / "bench.json"

#: a quoted number, an optional unit, then its source
QUOTE = re.compile(r"(-?\d[\d,]*(?:\.\d+)?)\s*(?:[A-Za-z%]+)?<!-- (bench|example): ([^,>]+?)(?:, scale ([\d.e+-]+))? -->")


def _pages() -> list[Path]:
    return [README] + sorted(p for p in (ROOT / "docs").rglob("*.md") if "figures" not in p.relative_to(ROOT / "docs").parts)


def _quotes() -> list[tuple[Path, float, str, str, float]]:
    out = []
    for page in _pages():
        for m in QUOTE.finditer(page.read_text(encoding="utf-8")):
            out.append((page, float(m.group(1).replace(",", "")), m.group(2), m.group(3).strip(),
                        float(m.group(4)) if m.group(4) else 1.0))
    return out


def _lookup(tree, path: str):
    node = tree
    for key in path.split("/"):
        node = node[key]
    return float(np.median(node)) if isinstance(node, list) else float(node)


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, re.S)


# --------------------------------------------------------------------------- README


def test_readme_is_a_short_front_door_with_the_picture_first_and_the_two_commands():
    text = README.read_text(encoding="utf-8")
    lines = text.splitlines()
    assert len(lines) <= 150, len(lines)
    assert lines[0].startswith("# ") and any(line.startswith("![") for line in lines[:4])
    picture = re.search(r"!\[[^\]]*\]\(([^)]+)\)", text).group(1)
    assert (ROOT / picture).is_file()
    # CI runs README's test command: keep it exactly
    assert "make test    # set up .venv with everything (the dev extra), run the test suite" in text
    assert "make sim" in text
    assert "*Hierarchical Control of Aerial Manipulation Vehicle*" in " ".join(text.split())
    assert "CITATION.cff" in text


def test_every_relative_link_of_the_readme_exists():
    text = README.read_text(encoding="utf-8")
    links = [t for t in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text) if not t.startswith("http")]
    assert len(links) >= 10
    missing = [t for t in links if not (ROOT / t).exists()]
    assert missing == []


def test_readme_python_blocks_run_as_pasted(tmp_path):
    blocks = _python_blocks(README.read_text(encoding="utf-8"))
    assert blocks, "README.md has no Python block"
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
        [str(ROOT / "src"), str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    for block in blocks:
        assert len(block.strip().splitlines()) <= 5  # a five-line quickstart
        proc = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
    # the quickstart says what it prints: the paper's task converges, as does Borinot's
    out = proc.stdout.split()
    assert out[:2] == ["ok", "True"] and out[-1] == "True", proc.stdout
    assert 55.0 < float(out[2]) < 70.0  # "~63 s"


# --------------------------------------------------------------------------- the numbers


def test_docs_quote_their_measured_numbers_with_a_source():
    kinds = {kind for _, _, kind, _, _ in _quotes()}
    assert kinds == {"bench", "example"}
    assert len(_quotes()) >= 25


def test_numbers_quoted_from_the_benchmarks_match_bench_json():
    bench = json.loads(BENCH.read_text())
    checked = 0
    for page, value, kind, path, scale in _quotes():
        if kind != "bench":
            continue
        source = _lookup(bench, path) * scale
        assert value == pytest.approx(source, rel=0.10), f"{page.name}: {value} vs bench.json {path} = {source:.4g}"
        checked += 1
    assert checked >= 5


@pytest.mark.docs
def test_numbers_quoted_from_the_examples_match_their_runs(example_runs):
    checked = 0
    for page, value, kind, path, scale in _quotes():
        if kind != "example":
            continue
        name, key = path.split("/", 1)
        numbers = example_runs[name][1]
        assert numbers is not None, f"examples/{name}.py wrote no numbers.json"
        source = _lookup(numbers, key) * scale
        assert value == pytest.approx(source, rel=0.10), f"{page.name}: {value} vs examples/{name}.py {key} = {source:.4g}"
        checked += 1
    assert checked >= 20


# --------------------------------------------------------------------------- the site


@pytest.mark.docs
def test_docs_site_builds_with_no_warning(example_runs, tmp_path):
    """``mkdocs build --strict`` of a copy of the tree, with the examples' figures as docs/figures/."""
    tree = tmp_path / "tree"
    tree.mkdir()
    shutil.copy(ROOT / "mkdocs.yml", tree)
    shutil.copy(ROOT / "BENCHMARKS.md", tree)
    shutil.copytree(ROOT / "docs", tree / "docs", ignore=shutil.ignore_patterns("figures"))
    for name in ("src", "derive"):
        (tree / name).symlink_to(ROOT / name)
    figures = next(iter(example_runs.values()))[0].parent
    shutil.copytree(figures, tree / "docs" / "figures")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=900)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "WARNING" not in log, log[-4000:]
    site = tmp_path / "site"
    for page in ("index.html", "getting-started.html", "api.html", "model-file.html", "benchmarks.html",
                 "tutorials/reach.html", "tutorials/sweeps.html"):
        assert (site / page).is_file(), page
    # the API reference is generated from the docstrings; the benchmarks page includes BENCHMARKS.md
    assert "Load a generated model" in (site / "api.html").read_text()
    assert "Batches: <code>amv_codegen.sim.run_batch</code>" in (site / "benchmarks.html").read_text()
    assert (site / "figures" / "reach" / "reach_error.png").is_file()


def test_every_page_of_docs_is_in_the_site_navigation():
    import yaml

    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text().replace("!!python", "#"))["nav"]

    def pages(node):
        if isinstance(node, str):
            yield node
        elif isinstance(node, list):
            for n in node:
                yield from pages(n)
        elif isinstance(node, dict):
            for n in node.values():
                yield from pages(n)

    listed = set(pages(nav))
    docs = {p.relative_to(ROOT / "docs").as_posix() for p in _pages()[1:]}
    assert docs == listed


def test_the_model_file_reference_example_converges(tmp_path):
    """The example of docs/model-file.md, derived and flown as written: its run ends converged."""
    example = (ROOT / "docs" / "model-file.md").read_text().split("```toml\n")[1].split("```")[0]
    (tmp_path / "two_link.toml").write_text(example)
    subprocess.run([sys.executable, "-m", "derive", str(tmp_path / "two_link.toml"), "--out", str(tmp_path / "gen"),
                    "--quiet"], check=True, capture_output=True, text=True, cwd=ROOT)
    from amv_codegen import load_model, sim

    result = sim.run(model=load_model(tmp_path / "gen" / "two_link"))
    assert result.status == "ok" and result.converged(), result.summary()["notes"]
