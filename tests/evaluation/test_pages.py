"""The results pages are written from the committed report.json and bench.json files (docs/results/README.md)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from exo_daemon.cli import main
from exo_daemon.evaluation import pages

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "docs" / "results"


def _copy(tmp_path: Path) -> Path:
    """docs/results (without the participants' files, which no page reads), README.md, pyproject.toml."""
    shutil.copytree(RESULTS, tmp_path / "docs" / "results", ignore=shutil.ignore_patterns("participants"))
    for name in ("README.md", "pyproject.toml"):
        shutil.copy(REPO / name, tmp_path / name)
    return tmp_path


def _texts(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.md"))}


def test_committed_pages_regenerate_identically(tmp_path: Path) -> None:
    copy = _copy(tmp_path)
    before = _texts(copy)
    for p in copy.rglob("report.md"):  # every run's page is written anew, not left as it was
        p.write_text("stale\n", encoding="utf-8")
    readme = copy / "README.md"
    readme.write_text(readme.read_text(encoding="utf-8").replace("92.3", "00.0"), encoding="utf-8")
    assert main(["report", str(copy / "docs" / "results")]) == 0
    after = _texts(copy)
    assert after.keys() == before.keys()
    assert [k for k in after if after[k] != before[k]] == []
    assert main(["report", str(copy / "docs" / "results"), "--check"]) == 0


def test_every_run_folder_is_one_per_dataset_and_protocol() -> None:
    runs = pages.read_runs(RESULTS)
    assert runs, "no report.json under docs/results"
    for run in runs:
        first, *rest = run.path.split("/")[1:]
        assert first == run.protocol and rest in ([], ["paper_nets"]), run.path
    assert all("participants" not in r.path for r in runs)


def test_check_names_a_page_that_differs_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = _copy(tmp_path)
    page = copy / "docs" / "results" / "hugadb" / "lopo" / "report.md"
    page.write_text("edited by hand\n", encoding="utf-8")
    assert main(["report", str(copy / "docs" / "results"), "--check"]) == 1
    assert str(page) in capsys.readouterr().err
    assert page.read_text(encoding="utf-8") == "edited by hand\n"


def _tiny(tmp_path: Path, bench: dict[str, object] | None) -> Path:
    """A results folder of one held-out run copied from the committed one, and a page with blocks."""
    root = tmp_path / "results"
    (root / "hugadb" / "lopo").mkdir(parents=True)
    shutil.copy(RESULTS / "hugadb" / "lopo" / "report.json", root / "hugadb" / "lopo" / "report.json")
    if bench is not None:
        (root / "bench.json").write_text(json.dumps(bench), encoding="utf-8")
    (root / "README.md").write_text(
        "kept\n<!-- generated: bench -->\nold\n<!-- /generated -->\nkept too\n"
        "<!-- generated: accuracy -->\n<!-- /generated -->\n",
        encoding="utf-8",
    )
    return root


def test_bench_targets_and_keys_are_read_as_they_come(tmp_path: Path) -> None:
    bench = {
        "stages_us": {"skc": {"p50": 61.5, "p99": 90.0}},  # the other stages absent
        "realtime": {"idle": {"ticks": 3961}},
        "targets": [
            {"figure": "CPU share", "measured": "5.1 %", "target": "≤ 10.0 %", "pass": True},
            {"figure": "misses", "value": 3.0, "target": "≤ 0", "pass": False},
            {"figure": "e2e", "value": None, "target": "≤ 2.00 ms", "pass": None},
        ],
        "new_key": {"nested": [1, 2]},
    }
    root = _tiny(tmp_path, bench)
    text = pages.generate(root)[root / "README.md"]
    assert (
        text.startswith("kept\n<!-- generated: bench -->\n") and "\nkept too\n" in text and "old" not in text
    )
    assert "| CPU share | 5.1 % | ≤ 10.0 % | pass |" in text
    assert "| misses | 3 | ≤ 0 | **FAIL** |" in text
    assert "| e2e | – | ≤ 2.00 ms | not run |" in text
    assert "| SKC / GVF update / one int8 net / float net (p50, µs) | 61.5 / – / – / – |  |  |" in text
    assert "throughput" not in text  # a row whose keys are all absent is left out
    full = "\n".join(pages.bench_all_block([], {"bench": bench}))
    assert "| `new_key.nested` | [1, 2] |" in full and "| `realtime.idle.ticks` | 3961 |" in full


def test_accuracy_table_takes_new_and_missing_keys(tmp_path: Path) -> None:
    root = _tiny(tmp_path, None)
    js = root / "hugadb" / "lopo" / "report.json"
    report = json.loads(js.read_text(encoding="utf-8"))
    report["nets"]["windowed_latent_gvf"]["heldout"]["transition_latency_s"] = {"mean": 0.4, "sd": 0.1}  # new
    del report["nets"]["no_gvf"]["heldout"]["steady_state_accuracy"]  # a missing one, older reports'
    js.write_text(json.dumps(report), encoding="utf-8")
    out = pages.generate(root)
    text = out[root / "README.md"]
    assert "| windowed_latent_gvf | 92.3 ± 4.6 |" in text and "| baseline: lda | 88.8 ± 6.6 |" in text
    assert "No `bench.json`" in text
    nulled = json.loads(json.dumps(report))
    nulled["baselines"]["lda"]["accuracy"]["mean"] = None  # null, as NaN is written
    lopo = "\n".join(pages.heldout_block([pages.Run("hugadb/lopo", nulled)], {}))
    assert "| baseline: lda | – | 74.5 |" in lopo and "| no_gvf | 92.2 ± 4.6 | 87.1 | – |" in lopo
    row = "| no_gvf (`windowed_latent_gvf`, GVF inputs zeroed) | 92.2 ± 4.6 | 87.1 ± 3.6 | — |"
    assert row in out[root / "hugadb" / "lopo" / "report.md"]
    del report["nets"]["no_gvf"]["heldout"]["accuracy"]  # one the run's renderer needs
    js.write_text(json.dumps(report), encoding="utf-8")
    with pytest.raises(pages.PageError, match="renderer cannot use it"):
        pages.generate(root)


def test_an_unknown_block_or_a_broken_report_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _tiny(tmp_path, None)
    (root / "README.md").write_text("<!-- generated: nonesuch -->\n<!-- /generated -->\n", encoding="utf-8")
    assert main(["report", str(root), "--page", str(root / "README.md")]) == 2
    assert "unknown generated block 'nonesuch'" in capsys.readouterr().err
    (root / "README.md").write_text("no blocks\n", encoding="utf-8")
    (root / "hugadb" / "lopo" / "report.json").write_text("{not json", encoding="utf-8")
    assert main(["report", str(root), "--page", str(root / "README.md")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "report.json" in err


def test_readme_is_short_and_no_heading_is_dated() -> None:
    assert len((REPO / "README.md").read_text(encoding="utf-8").splitlines()) <= 150
    dated = re.compile(r"^#+ .*([Rr]ound|20[0-9]{2}-[0-9]{2}-[0-9]{2})")
    pages_ = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
    assert [
        f"{p}:{line}"
        for p in pages_
        for line in p.read_text(encoding="utf-8").splitlines()
        if dated.match(line)
    ] == []


def test_relative_links_of_the_pages_exist() -> None:
    link = re.compile(r"\]\(([^)#:]+)(?:#[^)]*)?\)")
    missing = [
        f"{p.relative_to(REPO)}: {target}"
        for p in [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
        for target in link.findall(p.read_text(encoding="utf-8"))
        if not (p.parent / target).exists()
    ]
    assert missing == []


def test_switching_table_gives_the_never_used_mean_where_a_run_had_development_participants() -> None:
    def summary(mean: float, never: float) -> dict[str, float]:
        return {"mean": mean, "sd": 0.1, "mean_never_used": never, "n_never_used": 1}

    gate = {"transitions": {"false_switches_per_min_steady": summary(2.25, 0.5),
                            "by_second_contact": summary(0.6, 0.9)}}  # fmt: skip
    entry = {"heldout": {"transition_accuracy": summary(0.826, 0.9)}, "gate": gate}
    with_dev = {"protocol": "lopo", "dataset": "hugadb", "deployed_net": "w", "development": ["01"],
                "nets": {"w": entry, "no_gvf": entry}}  # fmt: skip
    without = {**with_dev, "dataset": "synthetic", "development": []}
    lines = pages.switching_block([pages.Run("a/lopo", with_dev), pages.Run("b/lopo", without)], {})
    assert lines[0] == "| figure | HuGaDB, all / never used | synthetic |"
    row = {ln.split(" | ")[0].lstrip("| "): ln for ln in lines[2:]}
    assert row["transitional accuracy, int8 votes (%)"].endswith("| 82.6 / 90.0 | 82.6 |")
    assert row["gate: false switches per minute, steady state"].endswith("| 2.25 / 0.50 | 2.25 |")
    assert row["gate: changes never reached (%)"].endswith("| – | – |")  # absent: one dash
