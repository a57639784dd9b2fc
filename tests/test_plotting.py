"""Evaluation-curve statistics and plots on synthetic run logs."""
import numpy as np
import pytest

from airl_torchrl.logger import RunLogger
from airl_torchrl.plotting import curve_stats, plot_curves


def fake_run(path, returns):
    log = RunLogger(path)
    for i, r in enumerate(returns):
        log.log_eval({"return": r, "return_learned": 2 * r}, step=(i + 1) * 100)
    return path / "eval.csv"


def test_curve_stats_mean_and_std_across_seeds(tmp_path):
    a = fake_run(tmp_path / "a", [1.0, 2.0, 3.0])
    b = fake_run(tmp_path / "b", [3.0, 4.0, 5.0, 6.0])  # a longer run: only common steps count
    steps, mean, std = curve_stats([a, b])
    np.testing.assert_array_equal(steps, [100, 200, 300])
    np.testing.assert_allclose(mean, [2.0, 3.0, 4.0])
    np.testing.assert_allclose(std, [1.0, 1.0, 1.0])
    _, mean_l, _ = curve_stats([a, b], column="return_learned")
    np.testing.assert_allclose(mean_l, [4.0, 6.0, 8.0])


def test_plot_writes_a_png(tmp_path):
    a = fake_run(tmp_path / "a", [1.0, 2.0])
    out = plot_curves({"method": [a]}, tmp_path / "plots" / "c.png", title="t", hlines={"expert": 2.5})
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_empty_log_is_an_error(tmp_path):
    (tmp_path / "eval.csv").write_text("step,return\n")
    with pytest.raises(ValueError, match="no evaluation rows"):
        curve_stats([tmp_path / "eval.csv"])


def test_plot_cli_writes_png_and_markdown_table(tmp_path, capsys):
    from airl_torchrl.cli import main

    fake_run(tmp_path / "m" / "s0", [1.0, 2.0])
    fake_run(tmp_path / "m" / "s1", [1.0, 4.0])
    out = tmp_path / "fig.png"
    assert main(["plot", "--runs", f"mine={tmp_path}/m/*/eval.csv", "--out", str(out),
                 "--hline", "expert=3"]) == 0
    assert out.is_file()
    table = out.with_suffix(".md").read_text()
    # final 2 and 4; the last 20% of 2 evaluations is the last one; stds 0 and 1 over the curve
    assert "| mine | 2 | 200 | 3.00 +- 1.00 | 3.00 +- 1.00 | 0.50 |" in table
    with pytest.raises(ValueError, match="matched none"):
        main(["plot", "--runs", f"x={tmp_path}/nothing/*.csv", "--out", str(out)])
    with pytest.raises(ValueError, match="has no column 'nosuch'; it has: step, return"):
        main(["plot", "--runs", f"mine={tmp_path}/m/*/eval.csv", "--out", str(out),
              "--column", "nosuch"])
    from airl_torchrl.cli import console  # as the command: one line, status 2
    assert console(["plot", "--runs", f"x={tmp_path}/nothing/*.csv", "--out", str(out)]) == 2


def test_plot_cli_draws_one_panel_per_env(tmp_path, monkeypatch):
    import airl_torchrl.plotting as plotting
    from airl_torchrl.cli import main

    for env in ("A-v0", "B-v0"):
        for method in ("td3", "dr"):
            fake_run(tmp_path / env / method / "s0", [1.0, 2.0])
    drawn = {}
    real = plotting.plot_panels

    def spy(panels, out, **kw):
        drawn.update(panels=panels, hlines=kw.get("hlines"))
        return real(panels, out, **kw)

    monkeypatch.setattr(plotting, "plot_panels", spy)
    out = tmp_path / "fig.png"
    runs = [f"{e}/{m}={tmp_path}/{e}/{m}/*/eval.csv" for e in ("A-v0", "B-v0") for m in ("td3", "dr")]
    assert main(["plot", "--runs", *runs, "--out", str(out), "--hline", "A-v0/expert=5"]) == 0
    assert list(drawn["panels"]) == ["A-v0", "B-v0"]
    assert list(drawn["panels"]["B-v0"]) == ["td3", "dr"]
    assert drawn["hlines"] == {"A-v0": {"expert": 5.0}}
    assert "| B-v0/dr | 1 | 200 | 2.00 +- 0.00 | 2.00 +- 0.00 | 0.00 |" in out.with_suffix(".md").read_text()


def test_ch4_report_table_on_synthetic_runs(tmp_path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "ch4_report", Path(__file__).resolve().parents[1] / "recipes" / "ch4_report.py")
    report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(report)
    for variant, q0s in (("td3", (1.0, 3.0)), ("dr_td3_advantage", (2.0, 2.0))):
        for seed, q0 in enumerate(q0s):
            log = RunLogger(tmp_path / "E-v0" / variant / f"seed_{seed}")
            for step, r in ((100, 1.0 + seed), (200, 2.0 + 2 * seed)):
                log.log_eval({"return": r, "critic_bias": q0 - 2.0, "critic_error_std": 0.5,
                              "critic_q0": q0, "mc_return0": 2.0}, step=step)
    panels = report.runs_by_env(tmp_path, ["E-v0"])
    assert list(panels["E-v0"]) == ["td3", "dr_td3_advantage"]  # the baseline first
    with pytest.raises(SystemExit, match="no runs under .*F-v0 \\(no such folder\\)"):
        report.runs_by_env(tmp_path, ["E-v0", "F-v0"])  # an env with no runs: one line
    md = report.table(panels)
    # td3: finals 2 and 4; curve std (0.5 at 100, 1.0 at 200) -> 0.75; bias -1 and 1; Q0 std 1
    assert "| E-v0 | td3 | 2 | 200 | 3.0 +- 1.0 | 0.8 | 0.00 +- 1.00 | 0.50 | 1.00 (0.00) |" in md
    assert "| E-v0 | dr_td3_advantage | 2 | 200 | 3.0 +- 1.0 | 0.8 | 0.00 +- 0.00 | 0.50 | 0.00 (0.00) |" in md


def test_plot_cli_refuses_a_reference_line_for_an_unknown_panel(tmp_path):
    from airl_torchrl.cli import main

    fake_run(tmp_path / "A-v0" / "td3" / "s0", [1.0, 2.0])
    with pytest.raises(ValueError, match="no panel 'B-v0'"):
        main(["plot", "--runs", f"A-v0/td3={tmp_path}/A-v0/td3/*/eval.csv",
              "--out", str(tmp_path / "f.png"), "--hline", "B-v0/expert=1"])


def test_a_column_added_on_resume_extends_the_eval_csv(tmp_path):
    from airl_torchrl.logger import read_eval_csv

    log = RunLogger(tmp_path)
    log.log_eval({"return": 1.0}, step=100)
    log.close()
    log = RunLogger(tmp_path)  # resumed, now with the critic's columns
    log.log_eval({"return": 2.0, "critic_bias": 0.5}, step=200)
    log.close()
    rows = read_eval_csv(tmp_path / "eval.csv")
    assert [r["return"] for r in rows] == [1.0, 2.0]
    assert np.isnan(rows[0]["critic_bias"]) and rows[1]["critic_bias"] == 0.5


def test_plot_table_gives_steps_to_reach_a_return_per_seed(tmp_path):
    from airl_torchrl.cli import main

    fake_run(tmp_path / "m" / "s0", [1.0, 2.0, 5.0])   # steps 100, 200, 300
    fake_run(tmp_path / "m" / "s1", [3.5, 1.0, 2.0])
    fake_run(tmp_path / "m" / "s2", [1.0, 1.0, 1.0])
    out = tmp_path / "fig.png"
    assert main(["plot", "--runs", f"mine={tmp_path}/m/s*/eval.csv", "--out", str(out),
                 "--reach", "3"]) == 0
    table = out.with_suffix(".md").read_text()
    assert "env steps to return >= 3 (per seed) |" in table
    assert table.splitlines()[-1].endswith(" 300, 100, never |"), table


def test_the_table_gives_the_mean_of_the_last_fifth_of_the_evaluations(tmp_path):
    """A run that touched a level once and fell is not reported at that level: the last 20%
    (2 of 10 evaluations here) is averaged beside the final value."""
    from airl_torchrl.plotting import final_table

    a = fake_run(tmp_path / "a", [0, 0, 0, 0, 0, 0, 0, 0, 10.0, 2.0])
    b = fake_run(tmp_path / "b", [0, 0, 0, 0, 0, 0, 0, 0, 4.0, 4.0])
    row = final_table({"m": [a, b]}).splitlines()[-1]
    assert row.startswith("| m | 2 | 1000 | 3.00 +- 1.00 | 5.00 +- 1.00 |"), row
