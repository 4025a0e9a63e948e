"""The repository explains itself: every relative link of its documentation resolves inside it."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")  # the target of a Markdown link or image


def _tracked(*patterns):
    out = subprocess.run(["git", "ls-files", *patterns], cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / name for name in out.stdout.split()]


def test_every_relative_link_of_the_docs_is_a_file_of_the_repository():
    pages = [ROOT / "README.md", *(ROOT / "docs").glob("*.md")]
    broken = []
    for page in pages:
        for target in LINK.findall(page.read_text()):
            if re.match(r"[a-z]+://|#|mailto:", target):
                continue
            path = (page.parent / target.split("#")[0]).resolve()
            if not path.is_relative_to(ROOT) or not path.exists():
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert pages and broken == []


def test_nothing_refers_outside_the_repository():
    files = _tracked("README.md", "docs", "tests", "*.py", "Makefile")
    offenders = [str(f.relative_to(ROOT)) for f in files if f.suffix in (".md", ".py", "") and "shared" + "/" in f.read_text()]
    assert files and offenders == []


def test_the_readme_is_short_and_shows_its_figures():
    text = (ROOT / "README.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(text) <= 12_000 and len(images) >= 3
    assert all((ROOT / image).is_file() for image in images)
    import make_docs
    assert {f"docs/figures/{name}.png" for name in make_docs.FIGURES} == set(images)  # `make docs` redraws them all


def test_the_tables_that_make_docs_reprints_are_those_of_the_docs():
    """The tables make_docs.py regenerates from data, from data of that shape, are the pages' rows."""
    import pandas as pd
    import pytest

    from harness import config
    import make_docs

    regrets = [35.7785, 2.18693, 0.268412, 0.0401, 0.00352411, 0.000411622, 4.41639e-05, 4.07402e-06, 3.55114e-07,
               7.1e-15]
    grid = pd.DataFrame({"noise_strength": 0.0, "horizon": range(10, 101, 10), "regret": regrets})
    row = make_docs.published_table(grid)[0]
    assert row == "| regret | 35.78 | 2.187 | 0.2684 | 0.0401 | 0.003524 | 0.0004116 | 4.416e-05 | 4.074e-06 | 3.551e-07 | < 1e-12 (rounding) |"
    best = pd.DataFrame({"noise_type": ["disturbance", "full"], "noise_strength": [0.1, 0.1], "k_star": [96, 74],
                         "k_star_p10": [48.9, 29.5], "k_star_p90": [93.3, 95.3], "gain": [0.972711, 0.606116],
                         "regret_at_k_star": [0.1, 2e4]})
    assert make_docs.best_horizon_table(best, 51.2, (0.1,)) == ["| 0.1 | 96 (49-93) | 0.973 | no horizon works | |"]

    adaptive = [pd.DataFrame({"controller": ["fixed-0", "gaps"], "cost_vs_lqr": [1.0, 0.74904]}),
                pd.DataFrame({"controller": ["fixed-0"], "cost_vs_lqr": [1.0]})]
    assert make_docs.adaptive_table(adaptive) == ["| `fixed-0` | 1.0000 | 1.0000 |", "| `gaps` | 0.7490 | |"]
    paper = pd.DataFrame({"controller": ["best-fixed", "averaged", "corrected"] * 2,
                          "noise_type": ["disturbance"] * 3 + ["full"] * 3, "noise_strength": 0.1,
                          "regret": [0.066744, 0.0064252, 0.00714, 3.3054, 0.053439, 0.05577]})
    assert make_docs.paper_system_table(paper, (0.1,)) == ["| 0.1 | 0.06674 | 0.096 | 0.11 | 3.305 | 0.016 | 0.017 |"]
    cumulative = paper[paper["noise_type"] == "disturbance"]
    assert make_docs.paper_system_table(cumulative, (0.1,)) == ["| 0.1 | 0.06674 | 0.096 | 0.11 |  |  |  |"]
    with pytest.raises(config.ConfigError, match="BEST_HORIZON_STRENGTHS: 0.2"):
        make_docs.paper_system_table(paper, (0.2,))
    names = ("best-fixed", "averaged", "corrected", "baps", "gaps", "gaps-final", "self-tuning-lambda")
    published = pd.DataFrame({"controller": names * 2, "noise_strength": 0.1, "episode": [0] * 7 + [1] * 7,
                              "regret": [5.0, 15.0, 3.0, 12.0, 0.5, 0.5, 0.7] + [7.0, 16.0, 3.5, 13.0, 0.7, 0.7, 0.5]})
    assert make_docs.published_methods_table(published, (0.1,)) == ["| 0.1 | 6 | 2.6 | 0.54 | 2.1 | 0.1 | 0.1 | 0.1 |"]
    with pytest.raises(config.ConfigError, match="BEST_HORIZON_STRENGTHS: 0.1 is not a noise strength"):
        make_docs.published_methods_table(published[published["controller"] != "baps"], (0.1,))
    network = pd.DataFrame({"controller": ["fixed-10", "fixed-100", "best-fixed", "bootstrap-horizon"],
                            "train_steps": 1000, "regret": [40.2012, 0.706875, 0.689607, 1.07952],
                            "diverged": [False, False, False, False], "median_horizon": [10.0, 100.0, 60.0, 52.5]})
    assert make_docs.network_table(network) == ["| 1,000 | 60 | 0.6896 | 0.7069 | 40.2 | 1.08 | 52.5 | 1.57 |"]
    diverged = network.assign(diverged=[False, True, False, True], regret=[731.88, 2.599e11, 494.24, 8.155e10])
    assert make_docs.network_table(diverged)[0].startswith("| 1,000 | 60 | 494.2 | 2.599e+11 (diverged) | 731.9 | "
                                                           "8.155e+10 (diverged) |")
    experiment_rows = pd.DataFrame({"train_steps": [10, 10, 50000, 50000], "horizon": [10, 50, 10, 50],
                                    "regret": [731.88, 1.019e7, 36.9878, 0.076079], "diverged": [False, True, False, False],
                                    "mae": [0.58045, 0.58045, 0.010612, 0.010612]})
    assert make_docs.network_experiment_table(experiment_rows, (10, 50000), (10, 50)) == [
        "| 10 | 732 | 1.02e7 (diverged) | 0.580 |", "| 50,000 | 37.0 | 0.0761 | 0.0106 |"]
    assert make_docs._three_digits(3078.2) == "3,080" and make_docs._three_digits(29244.7) == "29,200"
    year = pd.DataFrame({"controller": ["fixed-48", "fixed-48", "hedge", "hedge"],
                         "forecaster": ["sarimax", "perfect"] * 2, "year": [1.7366, 1.0, 1.7412, 1.00004],
                         "weeks_min": 1.0, "weeks_q25": [1.2851, 1.0, 1.2823, 0.9996], "weeks_median": 1.5,
                         "weeks_q75": [2.3801, 1.0, 2.3814, 1.0049], "weeks_max": 4.0})
    assert make_docs.building_year_table(year, ("hedge", "fixed-48"), ("sarimax", "perfect")) == [
        "| controller | sarimax | perfect |", "| `hedge` | 1.74 (1.28-2.38) | 1.00 (1.00-1.00) |",
        "| `fixed-48` | 1.74 (1.29-2.38) | 1.00 (1.00-1.00) |"]
    with pytest.raises(config.ConfigError, match="BUILDING_YEAR_CONTROLLERS: 'baps' on sarimax, perfect is not in"):
        make_docs.building_year_table(year, ("baps",), ("sarimax", "perfect"))


def test_make_docs_checks_the_building_year_table_against_its_csv_when_present(tmp_path, monkeypatch, capsys):
    """The year's table of docs/results.md is checked against figures/building_year.csv, and skipped without it."""
    import pandas as pd

    import make_docs

    # the tables of `make figures` and the figures are other tests': none here
    monkeypatch.setattr(make_docs, "copy_figures", lambda s: None)
    monkeypatch.setattr(make_docs.store, "read_table", lambda *a, **k: pd.DataFrame({"opt_cost": [1.0]}))
    for name in ("published_table", "network_experiment_table", "best_horizon_table", "adaptive_table"):
        monkeypatch.setattr(make_docs, name, lambda *a, **k: [])
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "results.md").write_text("| controller | sarimax |\n| `hedge` | 1.74 (1.28-2.38) |\n")
    common = [f"--docs_dir={docs}", f"--paper_system_dirs={tmp_path}/none", f"--published_dirs={tmp_path}/none",
              f"--network_adaptive_dir={tmp_path}/none", f"--suite_dirs={tmp_path}/none",
              "--building_year_controllers=hedge", "--building_year_forecasters=sarimax"]
    make_docs.main([*common, f"--building_year_csv={tmp_path}/missing.csv"])
    assert "skipping the building's year table" in capsys.readouterr().out
    path = tmp_path / "building_year.csv"
    pd.DataFrame({"controller": ["hedge"], "forecaster": ["sarimax"], "year": [1.7412], "weeks_q25": [1.2823],
                  "weeks_q75": [2.3814]}).to_csv(path, index=False)
    make_docs.main([*common, f"--building_year_csv={path}"])
    assert "table of the building's year: as the data say" in capsys.readouterr().out
    pd.DataFrame({"controller": ["hedge"], "forecaster": ["sarimax"], "year": [1.80], "weeks_q25": [1.2823],
                  "weeks_q75": [2.3814]}).to_csv(path, index=False)
    with pytest.raises(SystemExit) as stale:
        make_docs.main([*common, f"--building_year_csv={path}"])
    assert stale.value.code == 1 and "| `hedge` | 1.80 (1.28-2.38) |" in capsys.readouterr().out


def _drawn(figure_dir, names):
    figure_dir.mkdir()
    from PIL import Image
    for name in names:
        Image.new("RGB", (40, 20), "white").save(figure_dir / f"{name}.png")


def test_make_docs_skips_the_figures_of_a_longer_target_naming_it(tmp_path, capsys):
    import make_docs
    s = {"FIGURES": make_docs.FIGURES, "FIGURE_DIR": str(tmp_path / "fig"), "DOCS_DIR": str(tmp_path / "docs"), "WIDTH": 1000}
    by_figures = [name for name in make_docs.FIGURES if name not in make_docs.LONGER_TARGETS]
    assert by_figures and len(by_figures) < len(make_docs.FIGURES)
    _drawn(tmp_path / "fig", by_figures)  # what `make figures` leaves
    make_docs.copy_figures(s)
    out = capsys.readouterr().out
    assert sorted(p.stem for p in (tmp_path / "docs/figures").iterdir()) == sorted(by_figures)
    for name in make_docs.LONGER_TARGETS:
        assert f"skipping {tmp_path / 'fig' / name}.png: it does not exist (`{make_docs.LONGER_TARGETS[name]}` draws it" in out


def test_make_docs_stops_before_writing_when_a_figure_of_make_figures_is_missing(tmp_path, capsys):
    import make_docs
    s = {"FIGURES": make_docs.FIGURES, "FIGURE_DIR": str(tmp_path / "fig"), "DOCS_DIR": str(tmp_path / "docs"), "WIDTH": 1000}
    _drawn(tmp_path / "fig", make_docs.FIGURES[1:])
    with pytest.raises(SystemExit) as stop:
        make_docs.copy_figures(s)
    assert stop.value.code == 2 and f"{make_docs.FIGURES[0]}.png does not exist" in capsys.readouterr().err
    assert not (tmp_path / "docs").exists()
