"""The building on real weather (``make building``): regret against the horizon per forecaster and
season, the forecasters' own errors, and one week as a building engineer reads it.

From the grid script's runs of ``--system=building --predictions=weather``, one folder per season
(BUILDING_DIRS), and run_export_predictions.py's forecast_errors.csv of the same weeks
(FORECAST_DIRS):

- ``building_regret``: regret (cost minus OPT's, the clairvoyant controller's, in the cost's units)
  against the horizon k in hours, one line per forecaster, one panel per season (a linear axis:
  with real forecasts the forecaster matters far more than the horizon);
- ``building_forecast_errors``: RMSE of the outdoor temperature [C] and of the irradiance [W/m^2]
  against the lookahead, one line per forecaster, one row of panels per season;
- ``building_online``: the regret of every online controller (run_adaptive_horizon.py on the same
  weeks and forecasts, ONLINE_DIRS) on each forecaster's predictions, one panel per season;
- ``building_week``: one week as a building engineer reads it: the outdoor temperature with the
  forecast fan of FAN_FORECASTER (its forecasts made at FAN_HOURS, drawn over the next
  FAN_LOOKAHEAD hours; WEEK_FORECAST_DIR, run_export_predictions.py's weather.npz), the indoor air
  temperature of MPC at horizon WEEK_HORIZON on each of WEEK_FORECASTERS (WEEK_DIR) with the comfort
  reference in occupied hours, the heating power, the horizon WEEK_CONTROLLER chose online on the
  same forecasts (WEEK_ONLINE_DIR), and the irradiance. Nothing is recomputed: three runs' files.

It prints, per season and forecaster, the best horizon k* (the least regret over the horizons run)
and the cost there relative to the perfect forecast's at its own k*. With the online controllers'
run of the year (YEAR_DIR, ``make building-year``, its costs per week: ``--cost_period=168``) it
writes ``building_year.csv`` into FIGURE_DIR and prints it: per controller and forecaster, the
year's cost relative to MPC with perfect forecasts (REFERENCE on the forecaster "perfect" of the
same run), and the spread of the same ratio over the year's own weeks (each week's cost over
REFERENCE's on perfect forecasts in that week): their least, quartiles and largest. A missing
folder is skipped.

    python plot_building.py
    python plot_building.py --building_dirs=/tmp/b --forecast_dirs=/tmp/f --week_dir=/tmp/b --figure_dir=/tmp/fig
"""

from harness import signals  # noqa: F401, I001 (first: from here on Ctrl-C ends the script in one line)
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from harness import config, store
import plotting
from predictions import weather as forecasts
from systems import building

# -----------------------------------------------------------------------------------------------
SEASONS = ("winter", "spring", "summer", "autumn")  # the panels, in order (`make building`'s weeks)
BUILDING_DIRS = tuple(f"data/building_{season}" for season in SEASONS)  # run_ltv_with_param_noise.py, one a season
FORECAST_DIRS = tuple(f"data/forecasts_{season}" for season in SEASONS)  # run_export_predictions.py, the same weeks
ONLINE_DIRS = tuple(f"data/online_building_{season}" for season in SEASONS)  # run_adaptive_horizon.py, the same weeks
YEAR_DIR = "data/online_building_year"  # run_adaptive_horizon.py on the year (make building-year)
REFERENCE = "fixed-48"  # the controller that, on perfect forecasts, every cost is relative to
WEEK_DIR = "data/building_winter"  # the grid run whose week is drawn (its indoor temperatures and powers)
WEEK_FORECAST_DIR = "data/forecasts_winter"  # run_export_predictions.py of the same week: its weather.npz
WEEK_ONLINE_DIR = "data/online_building_winter"  # run_adaptive_horizon.py on the same week: the horizons chosen
WEEK_FORECASTERS = ("perfect", "persistence", "sarimax")  # the controllers drawn in the week
WEEK_HORIZON = 24  # hours: the horizon of the week's controllers
WEEK_CONTROLLER = "baps"  # the online controller whose horizon, chosen as it runs, is drawn
FAN_FORECASTER = "sarimax"  # the forecaster whose forecasts are drawn as a fan
FAN_HOURS = (6, 30, 54, 78, 102, 126, 150)  # hours of the week at which the fan's forecasts were made
FAN_LOOKAHEAD = 24  # hours: how far each of them is drawn
FIGURE_DIR = "figures"  # output folder for the figures
# -----------------------------------------------------------------------------------------------

_COLUMNS = ("forecaster", "horizon", "seed", "cost", "regret", "diverged", "start_day")


def validate(s):
    for name in ("BUILDING_DIRS", "FORECAST_DIRS", "ONLINE_DIRS"):
        if len(s[name]) != len(s["SEASONS"]):
            raise config.ConfigError(f"{name}: one folder per season of SEASONS ({len(s['SEASONS'])}), got "
                                     f"{len(s[name])}")
    config.check_numbers("WEEK_HORIZON", s["WEEK_HORIZON"], 1, integer=True)
    config.check_numbers("FAN_HOURS", s["FAN_HOURS"], 0, integer=True)
    config.check_numbers("FAN_LOOKAHEAD", s["FAN_LOOKAHEAD"], 1, integer=True)


def producer(script, folder):
    return store.makefile_command(script, folder, "building")


def main(argv=None):
    s = plotting.configure(globals(), argv, validate)
    runs = {season: store.read_table_if_present(Path(folder) / "results.csv", _COLUMNS,
                                                producer("run_ltv_with_param_noise.py", folder))
            for season, folder in zip(s["SEASONS"], s["BUILDING_DIRS"])}
    errors = {season: store.read_table_if_present(Path(folder) / "forecast_errors.csv",
                                                  ("forecaster", "variable", "lookahead", "rmse", "bias"),
                                                  producer("run_export_predictions.py", folder))
              for season, folder in zip(s["SEASONS"], s["FORECAST_DIRS"])}
    online = {season: store.read_table_if_present(Path(folder) / "results.csv",
                                                  ("controller", "forecaster", "seed", "episode", "cost", "regret",
                                                   "diverged"),
                                                  producer("run_adaptive_horizon.py", folder))
              for season, folder in zip(s["SEASONS"], s["ONLINE_DIRS"])}
    week_files = (Path(s["WEEK_DIR"], "results.csv"), Path(s["WEEK_FORECAST_DIR"], "weather.npz"))
    week = week_data(s) if all(path.is_file() for path in week_files) else None  # read before any figure
    runs = {season: table for season, table in runs.items() if table is not None}
    errors = {season: table for season, table in errors.items() if table is not None}
    if runs:
        print(best_horizons(runs).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
        plot_regret(runs, s)
    if errors:
        plot_errors(errors, s)
    online = {season: table for season, table in online.items() if table is not None}
    if online:
        for season, table in online.items():
            print(f"{season}: regret of every online controller (rows) on every forecaster's predictions (columns)")
            print(online_table(table).to_string(float_format=lambda v: f"{v:.4g}"))
        plot_online(online, s)
    year = store.read_table_if_present(Path(s["YEAR_DIR"]) / "results.csv",
                                       ("controller", "forecaster", "seed", "episode", "cost", "diverged"),
                                       store.makefile_command("run_adaptive_horizon.py", s["YEAR_DIR"], "building-year"))
    if year is not None and not weekly_costs(s["YEAR_DIR"]):
        print(f"skipping building_year.csv: {s['YEAR_DIR']} holds no costs per week (run before --cost_period; "
              "`make building-year` remakes it)")
    elif year is not None:
        made_year = store.makefile_command("run_adaptive_horizon.py", s["YEAR_DIR"], "building-year")
        weekly = store.read_arrays(s["YEAR_DIR"], ("period_cost",), len(year), made_year)["period_cost"]
        costs = year_table(year, weekly, s["REFERENCE"])
        store.write_table(costs, Path(s["FIGURE_DIR"]) / "building_year.csv")
        print(f"the year's cost relative to {s['REFERENCE']} on perfect forecasts, and its spread over the year's "
              f"{weekly.shape[1]} weeks (-> {s['FIGURE_DIR']}/building_year.csv)")
        print(costs.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    if week is not None:
        plot_week(week, s)
    else:
        missing, script = next((path, script) for path, script in zip(week_files, ("run_ltv_with_param_noise.py",
                                                                                  "run_export_predictions.py"))
                               if not path.is_file())
        print(f"skipping building_week: {missing} does not exist (run `python {producer(script, missing.parent)}` "
              "to make it)")


def weekly_costs(folder):
    """Whether the run of ``folder`` wrote the costs of its periods (run_adaptive_horizon.py's COST_PERIOD)."""
    record = store.read_settings(folder).get("settings", {})
    return bool(record.get("COST_PERIOD"))


def best_horizons(runs):
    """Per season and forecaster: k*, the least seed-mean regret's horizon, its regret and cost relative to perfect's."""
    rows = []
    for season, table in runs.items():
        mean = table[~table["diverged"]].groupby(["forecaster", "horizon"])[["cost", "regret"]].mean()
        perfect = mean.loc["perfect", "cost"].min() if "perfect" in mean.index else np.nan
        for forecaster, group in mean.groupby(level="forecaster", sort=False):
            k = group["regret"].idxmin()[1]
            rows.append({"season": season, "forecaster": forecaster, "k_star": k, "regret": group.loc[(forecaster, k), "regret"],
                         "cost_vs_perfect": group.loc[(forecaster, k), "cost"] / perfect})
    return pd.DataFrame(rows)


def plot_regret(runs, s):
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 3.6), squeeze=False, constrained_layout=True)
    for ax, (season, table) in zip(axes.flat, runs.items()):
        for forecaster in dict.fromkeys(table["forecaster"]):  # a linear axis: the forecasters' gaps, not decades
            stats = plotting.seed_stats(table[table["forecaster"] == forecaster], "horizon", "regret")
            ax.plot(stats.index, stats["mean"], marker="o", markersize=3, label=forecaster)
        ax.set_xscale("log")
        ax.set_ylim(bottom=0.0)
        ax.set_title(f"{season} (a week from day {int(table['start_day'].iloc[0])})", fontsize=10)
        ax.set_xlabel("horizon k [h]")
        ax.grid(True, which="major", alpha=0.3)
    axes.flat[0].set_ylabel("regret (cost - cost of OPT)")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("The building on real weather: regret against the horizon, per forecaster")
    plotting.save(fig, s["FIGURE_DIR"], "building_regret")


def plot_errors(errors, s):
    variables = {"temperature": "outdoor temperature RMSE [C]", "ghi": "irradiance RMSE [W/m^2]"}
    fig, axes = plt.subplots(len(errors), 2, figsize=(9, 2.8 * len(errors)), squeeze=False, constrained_layout=True,
                             sharex=True)
    for row, (season, table) in zip(axes, errors.items()):
        for ax, (variable, label) in zip(row, variables.items()):
            rows = table[table["variable"] == variable]
            for forecaster, group in rows.groupby("forecaster", sort=False):
                ax.plot(group["lookahead"], group["rmse"], label=forecaster)
            ax.set_title(f"{season}: {label}", fontsize=9)
            ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("lookahead [h]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("The forecasters' own errors, over the solves of each week")
    plotting.save(fig, s["FIGURE_DIR"], "building_forecast_errors")


def online_table(table):
    """Regret per controller (rows, in the run's order) and forecaster (columns), the mean over seeds and episodes."""
    ok = table[~table["diverged"]]
    mean = ok.groupby(["controller", "forecaster"], sort=False)["regret"].mean().unstack("forecaster")
    return mean.reindex(index=list(dict.fromkeys(table["controller"])), columns=list(dict.fromkeys(table["forecaster"])))


def relative_costs(table, reference):
    """Cost per controller and forecaster over that of ``reference`` on the forecaster "perfect" (mean over seeds)."""
    cost = table.groupby(["controller", "forecaster"], sort=False)["cost"].mean()
    if (reference, "perfect") not in cost.index:
        return None
    return cost / cost.loc[(reference, "perfect")]


def year_table(year, weekly, reference):
    """Per controller and forecaster: the year's cost over ``reference``'s on perfect forecasts, and the spread of
    that ratio over the year's weeks (``weekly [rows, weeks]``: each row's cost per week, the rows of ``year``):
    their least, quartiles (q25, median, q75) and largest. Seeds are averaged first, week by week."""
    ratios = relative_costs(year, reference)
    if ratios is None:
        print(f"the year's run has no {reference} on perfect forecasts: no relative costs (--reference=...)")
        return pd.DataFrame()
    weeks = pd.DataFrame(weekly, index=pd.MultiIndex.from_frame(year[["controller", "forecaster"]]))
    weeks = weeks.groupby(level=["controller", "forecaster"], sort=False).mean()
    weeks = weeks / weeks.loc[(reference, "perfect")]  # [rows, weeks]: each week's ratio
    out = ratios.rename("year").reset_index()
    spread = weeks.reindex(pd.MultiIndex.from_frame(out[["controller", "forecaster"]])).to_numpy()
    for name, q in (("weeks_min", 0.0), ("weeks_q25", 0.25), ("weeks_median", 0.5), ("weeks_q75", 0.75),
                    ("weeks_max", 1.0)):
        out[name] = np.quantile(spread, q, axis=1)
    return out


def plot_online(online, s):
    fig, axes = plt.subplots(1, len(online), figsize=(4.6 * len(online), 3.8), squeeze=False, constrained_layout=True)
    for ax, (season, table) in zip(axes.flat, online.items()):
        regret = online_table(table)
        shown = [name for name in regret.index if not name.startswith("fixed-")]  # the fixed ones: best-fixed
        positions = np.arange(len(regret.columns))
        for i, controller in enumerate(shown):
            ax.plot(positions + 0.08 * (i - len(shown) / 2), regret.loc[controller], linestyle="none", marker="o",
                    markersize=4, label=controller)
        ax.set_xticks(positions, regret.columns, rotation=35, ha="right", fontsize=8)
        ax.set_ylim(bottom=0.0)
        ax.set_title(season, fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
    axes.flat[0].set_ylabel("regret (cost - cost of OPT)")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Horizons and trusts chosen online on each forecaster's predictions (best-fixed: the best "
                 "fixed horizon in hindsight)")
    plotting.save(fig, s["FIGURE_DIR"], "building_online")


def _refuse(message):
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def week_data(s):
    """The week's files, read and checked before any figure: the grid run's rows and trajectories, the exported
    weather and forecasts, and the online run's horizons (if WEEK_ONLINE_DIR holds the same week)."""
    folder, exported, online = s["WEEK_DIR"], s["WEEK_FORECAST_DIR"], s["WEEK_ONLINE_DIR"]
    made_by = producer("run_ltv_with_param_noise.py", folder)
    table = store.read_table(Path(folder) / "results.csv", _COLUMNS, made_by)
    arrays = store.read_arrays(folder, ("x", "u"), len(table), made_by)
    settings = store.read_settings(folder)["settings"]
    T = arrays["u"].shape[1]
    if settings.get("SYSTEM") != "building":
        _refuse(f"WEEK_DIR: {folder} holds SYSTEM {settings.get('SYSTEM')!r}, not the building: give a folder of "
                "--system=building")
    listed = store.read_table(Path(exported) / "predictions.csv", ("forecaster", "file", "episode_length", "lookahead"),
                              producer("run_export_predictions.py", exported))
    record = store.read_settings(exported)
    why = store.mismatch(exported, {"weather.npz": record.get("results", {}).get("files", {}).get("weather.npz", "")})
    if why is not None:
        _refuse(f"WEEK_FORECAST_DIR: {why}; rerun `python {producer('run_export_predictions.py', exported)}`")
    day = record["settings"].get("START_DAY")
    if day != settings["START_DAY"] or int(listed["episode_length"].iloc[0]) != T:
        _refuse(f"WEEK_FORECAST_DIR: {exported} holds {int(listed['episode_length'].iloc[0])} h from day {day}, "
                f"WEEK_DIR {folder} {T} h from day {settings['START_DAY']}: give the forecasts of the same week")
    with np.load(Path(exported) / "weather.npz", allow_pickle=False) as data:
        weather = {name: data[name] for name in ("observed", "forecast", "weight")}
    horizons = None
    if Path(online, "results.csv").is_file():
        made_online = producer("run_adaptive_horizon.py", online)
        rows = store.read_table(Path(online) / "results.csv", ("controller", "forecaster"), made_online)
        ran = store.read_settings(online)["settings"]
        if (ran.get("START_DAY"), ran.get("EPISODE_LENGTH")) != (settings["START_DAY"], T):
            _refuse(f"WEEK_ONLINE_DIR: {online} runs {ran.get('EPISODE_LENGTH')} h from day {ran.get('START_DAY')}, "
                    f"WEEK_DIR {folder} {T} h from day {settings['START_DAY']}: give the online run of the same week")
        traced = store.read_arrays(online, ("time", "horizon"), len(rows), made_online)
        horizons = {"rows": rows, "time": traced["time"], "horizon": traced["horizon"]}
    else:
        print(f"{online}/results.csv does not exist: the week is drawn without the horizons chosen online")
    return {"table": table, "arrays": arrays, "weather": weather, "forecasters": list(listed["forecaster"]),
            "online": horizons, "T": T, "start_day": settings["START_DAY"]}


def plot_week(week, s):
    table, arrays, weather, T = week["table"], week["arrays"], week["weather"], week["T"]
    hours = np.arange(T + 1)
    fig, axes = plt.subplots(4, 1, figsize=(11, 9.5), sharex=True, constrained_layout=True,
                             gridspec_kw={"height_ratios": [3, 2, 1.2, 1.2]})
    observed = weather["observed"]
    axes[0].plot(hours, observed[:T + 1, 0], color="0.35", lw=1.2, label="outdoor (TMY3)")
    if s["FAN_FORECASTER"] in week["forecasters"]:
        fan = weather["forecast"][week["forecasters"].index(s["FAN_FORECASTER"])]  # [T, K, 2]
        reach = min(s["FAN_LOOKAHEAD"], fan.shape[1])
        for n, hour in enumerate(h for h in s["FAN_HOURS"] if h < T):
            ahead = min(reach, T + 1 - hour)
            axes[0].plot(hour + np.arange(ahead), fan[hour, :ahead, 0], color="tab:purple", lw=0.9, alpha=0.8,
                         label=f"{s['FAN_FORECASTER']} forecasts, {reach} h ahead" if n == 0 else None)
            axes[0].plot(hour, fan[hour, 0, 0], marker="o", markersize=2.5, color="tab:purple")
    else:
        print(f"{s['WEEK_FORECAST_DIR']}: no forecasts of {s['FAN_FORECASTER']!r}; the fan is not drawn")
    occupied = np.where(weather["weight"][:T + 1] >= 1.0, building.THETA_REF, np.nan)
    axes[0].plot(hours, occupied, color="k", lw=1.5, linestyle="--", label="comfort reference, occupied hours")
    drawn, colours = [], {}
    for forecaster in s["WEEK_FORECASTERS"]:
        rows = np.flatnonzero((table["forecaster"] == forecaster) & (table["horizon"] == s["WEEK_HORIZON"]))
        if not rows.size:
            print(f"{s['WEEK_DIR']}: no run of forecaster {forecaster!r} at horizon {s['WEEK_HORIZON']}; not drawn")
            continue
        i = rows[0]
        air = arrays["x"][i, :, 0] + building.THETA_0
        line, = axes[0].plot(hours, air, lw=1.2, label=f"indoor air, MPC on {forecaster}")
        colours[forecaster] = line.get_color()
        axes[1].step(hours[:-1], arrays["u"][i, :, 0], where="post", lw=1.0, color=line.get_color(), label=forecaster)
        drawn.append(forecaster)
    axes[0].set_ylabel("temperature [C]")
    axes[0].legend(fontsize=7, ncol=3)
    axes[1].axhline(0.0, color="0.7", lw=0.8)
    axes[1].set_ylabel("heating power [kW]\n(negative: cooling)")
    axes[1].legend(fontsize=7, ncol=len(drawn) or 1)
    online = week["online"]
    if online is not None:
        for forecaster in s["WEEK_FORECASTERS"]:
            rows = np.flatnonzero((online["rows"]["controller"] == s["WEEK_CONTROLLER"])
                                  & (online["rows"]["forecaster"] == forecaster))
            if rows.size and np.isfinite(online["horizon"][rows[0]]).any():
                axes[2].step(online["time"][rows[0]], online["horizon"][rows[0]], where="post", lw=1.0,
                             color=colours.get(forecaster), label=forecaster)
        axes[2].legend(fontsize=7, ncol=len(drawn) or 1)
    axes[2].set_ylabel(f"horizon [h]\n{s['WEEK_CONTROLLER']}, online")
    axes[3].fill_between(hours, observed[:T + 1, forecasts.GHI], color="gold", alpha=0.6)
    axes[3].set_ylabel("GHI [W/m^2]")
    axes[3].set_xlabel(f"hour of the week from day {week['start_day']}")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_xticks(np.arange(0, T + 1, 24))
    fig.suptitle(f"A week of the building: MPC with a {s['WEEK_HORIZON']} h horizon on each forecaster's weather, "
                 f"and the horizon {s['WEEK_CONTROLLER']} chooses online")
    plotting.save(fig, s["FIGURE_DIR"], "building_week")


if __name__ == "__main__":
    main()
