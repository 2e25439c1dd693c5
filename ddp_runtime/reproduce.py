"""The eight experiments of section 4.4 (2 robots x 4 input modes), in each setting, plus the
box-QP runs of an Euler model against the true physics; 2x2 figures and a results.md table."""
from __future__ import annotations



from .experiments import METHOD_LABELS, Setting, load_config, make_config, run_curves, run_swingup, save_run
from .io import ensure_dir, write_json, write_text
from .results import RunSummary
from .types import InputMode, Integrator

MODES = (InputMode.NONE, InputMode.CLAMP, InputMode.SQUASH, InputMode.BOXQP)


def _fmt(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


def results_table(summaries: list[RunSummary]) -> str:
    head = ("| setting | model / plant | robot | method | success | t_upright [s] | final |q err| [rad] | "
            "max abs u [N m] | violations | step p50 / p99 / max [ms] | iters/step | wall [s] |\n")
    head += "|" + "---|" * 12 + "\n"
    rows = []
    for s in summaries:
        qe = max(s.final_q_error)
        sm = s.step_ms
        rows.append(f"| {s.setting.value} | {s.controller_integrator.value} / {s.plant.value} | {s.robot} | "
                    f"{METHOD_LABELS[s.method]} | {'yes' if s.success else 'no'} | "
                    f"{_fmt(s.t_upright)} | {qe:.2e} | {s.max_abs_u:.3f} | {s.bound_violations} | "
                    f"{_fmt(sm.p50)} / {_fmt(sm.p99)} / {_fmt(sm.max)} | "
                    f"{s.iterations_per_step.mean:.2f} | {s.wall_s:.1f} |")
    return head + "\n".join(rows) + "\n"


def reproduce(out_dir, robots=("pendubot", "acrobot"), settings=("realistic", "paper"), config_path=None,
              overrides=None, figures=True, progress=True, euler_vs_true=True) -> list[RunSummary]:
    out = ensure_dir(out_dir)
    cfg = load_config(config_path)
    overrides = {k: v for k, v in (overrides or {}).items() if k not in ("setting", "controller_integrator")}
    summaries = []
    for setting in settings:
        for robot in robots:
            curves = []
            for mode in MODES:
                config = make_config(robot, mode, cfg, setting=Setting(setting), **overrides)
                res = run_swingup(config, progress=progress)
                save_run(res, out / setting / f"{robot}_{mode.value}", figures=figures)
                summaries.append(res.summary)
                if figures:
                    from .arm import plotting
                    curves.append(run_curves(res, plotting))
            if figures:
                from .arm import plotting
                plotting.plot_mode_grid(curves, f"{robot}: {setting} setting ({curves[0].t[-1]:.0f} s, "
                                        f"T = {config.dt} s, N = {config.horizon})",
                                        out / f"{robot}_{setting}_modes.png")
                plotting.plot_frames_strip(res.run.t, res.run.X, out / f"{robot}_{setting}_boxqp_frames.png",
                                           title=f"{robot}, box-QP, {setting} setting")
    if euler_vs_true and "realistic" in settings:
        for robot in robots:
            config = make_config(robot, InputMode.BOXQP, cfg, setting=Setting.REALISTIC,
                                 controller_integrator=Integrator.EULER, **overrides)
            res = run_swingup(config, progress=progress)
            save_run(res, out / "euler_model_vs_true" / f"{robot}_boxqp", figures=figures)
            summaries.append(res.summary)
    write_json(out / "results.json", summaries)
    text = "# Swing-up results\n\n" + results_table(summaries)
    write_text(out / "results.md", text)
    print(text)
    return summaries

