"""The code-generation commands of the ``sdtrack`` CLI: ``codegen``, ``sil``, ``pil``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from sdtrack.cli.main import OutOption, _fail, _note, _out_path, _progress, _say, app
from sdtrack.errors import ParameterError, SdtrackError

ScenarioArg = Annotated[Path, typer.Argument(help="Scenario TOML file (digital law: sd or "
                                                  "cthold).")]
Float32 = Annotated[bool, typer.Option("--float32", help="Floating-point laws: C in float "
                                       "instead of double.")]
FLOAT_SIL_TOLERANCE = 1e-12
"""Largest relative mismatch of a double-precision SIL run that passes."""
FLOAT32_SIL_TOLERANCE = 1e-3
"""... and of a ``--float32`` one: float's 2^-24 rounding, amplified by the closed loop (the
paper scenario: 2e-4)."""


def _digital(scenario: Path):
    from sdtrack.config.scenario import digital_run, load_scenario

    return digital_run(load_scenario(scenario), scenario.parent)


def _noiseless(run, command: str) -> None:
    """Refuse a scenario with measurement noise: ``command`` runs the deliverable on
    noiseless samples (its API has no noise input), so the noise would be dropped."""
    if run.noise is not None:
        raise ParameterError(f"noise_std: sdtrack {command} runs the generated C on the "
                             "plant's noiseless samples, so the scenario's measurement noise "
                             f"would be dropped; set noise_std = 0 for {command} (simulate "
                             "runs the law with noise)")


def _limits_note(run) -> str:
    """The README's word on a scenario's ``[limits]`` that the generated law does not apply
    (the saturating actuator's, as in the simulation; the predictive and steering laws plan
    within them), or ''."""
    import math

    from sdtrack.laws.predictive import PredictiveSD
    from sdtrack.laws.steering import SteeringSD

    if (run.input_limits is None or isinstance(run.controller, PredictiveSD | SteeringSD)
            or not any(math.isfinite(v) for v in run.input_limits)):
        return ""
    names = run.plant.input_names
    shown = ", ".join(f"|{n}| <= {v:g}" for n, v in zip(names, run.input_limits, strict=True))
    return ("## Actuator limits\n\n"
            f"The scenario's [limits] ({shown}) are the actuator's, as in the simulation: "
            "sdtrack_step does not saturate its outputs, so the actuator or its driver must.")


def _check_empty(out: Path, force: bool) -> None:
    from sdtrack.validation import check_output_dir

    check_output_dir(out)
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ParameterError(f"--out {out} exists and is not empty; choose an empty folder "
                             "or pass --force to replace the generated files in it")


@app.command()
def codegen(
    scenario: ScenarioArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for sdtrack_law.h, "
                                      "sdtrack_law.c and README.md (created).",
                                      parser=_out_path)],
    float32: Float32 = False,
    force: Annotated[bool, typer.Option("--force", help="Write into a folder that is not "
                                        "empty.")] = False,
    with_reference: Annotated[bool, typer.Option(
        "--with-reference", help="Also generate the scenario's reference (sinusoid or circle) "
        "in the law's arithmetic: sdtrack_reference, sdtrack_step_at.")] = False,
) -> None:
    """Generate C99 for a scenario's law: integer-only in fixed point, bit-true to simulate."""
    from sdtrack.deploy import generate
    from sdtrack.run.outdir import staged_output

    try:
        _check_empty(out, force)
        with _progress(3, f"codegen {scenario.name}") as step:
            run = _digital(scenario)
            step(f"scenario {run.name} (type table, limits, timing)")
            if float32 and run.arithmetic is not None:
                raise ParameterError("--float32 applies to floating-point scenarios; this one "
                                     "is fixed point (arithmetic = 'fixed')")
            claw = generate(run.controller, run.plant, run.period, run.arithmetic,
                            float32=float32, title=run.name,
                            reference=run.reference if with_reference else None)
            limits_note = _limits_note(run)
            if limits_note:
                from dataclasses import replace

                claw = replace(claw, readme=f"{claw.readme.rstrip()}\n\n{limits_note}\n")
            step("generated the C")
            with staged_output(out) as stage:
                claw.write(stage)
            step(f"wrote {out}")
    except (SdtrackError, OSError) as err:
        _fail(err)
    for w in run.warnings:
        _note(w)
    if limits_note:
        _note(limits_note.splitlines()[-1])
    kind = "integer-only fixed point" if claw.fixed else claw.real
    _say(f"Wrote sdtrack_law.h, sdtrack_law.c and README.md ({kind}) to {out}")


@app.command()
def sil(
    scenario: ScenarioArg,
    out: OutOption = Path("results"),
    float32: Float32 = False,
) -> None:
    """Software in the loop: the generated C, compiled here, in closed loop with the plant,
    against the simulation (fixed point: 0 LSB expected). Exit 1 on a mismatch."""
    from sdtrack.deploy.sil import run_sil
    from sdtrack.engine.compiler import find_cc
    from sdtrack.laws.registry import require
    from sdtrack.run.outdir import staged_output
    from sdtrack.validation import check_output_dir

    try:
        check_output_dir(out)
        with _progress(3, f"sil {scenario.name}") as step:
            run = _digital(scenario)
            require(run.controller, "sil")
            _noiseless(run, "sil")
            find_cc()
            if float32 and run.arithmetic is not None:
                raise ParameterError("--float32 applies to floating-point scenarios; this one "
                                     "is fixed point (arithmetic = 'fixed')")
            step(f"scenario {run.name}")
            res = run_sil(run.controller, run.reference, run.x0, run.period, run.t_end,
                          plant=run.plant, arithmetic=run.arithmetic, float32=float32,
                          title=run.name, timing=run.timing, input_limits=run.input_limits,
                          truth=run.truth)
            step("compiled the C and ran it in closed loop")
            name = f"{run.name}.sil.csv"
            with staged_output(out) as stage:
                res.to_csv(stage / name)
            step(f"wrote {name}")
    except (SdtrackError, OSError) as err:
        _fail(err)
    _say(res.report())
    _say(f"Wrote {name} (C and simulation side by side) to {out}")
    worst = max(res.mismatch().values(), default=0.0)
    tolerance = (getattr(res.claw, "float32_tolerance", FLOAT32_SIL_TOLERANCE) if float32
                 else FLOAT_SIL_TOLERANCE)  # the predictive law's own float32 budget
    ok = res.bit_true if res.fixed else worst <= tolerance  # inf (NaN on one side) fails
    if not ok:
        _say("SIL FAILED: the C differs from the simulation")
        raise typer.Exit(code=1)
    _say("SIL passed" + (" (bit-true)" if res.bit_true else f" (<= {worst:.2g} relative)"))


@app.command()
def pil(
    scenario: ScenarioArg,
    out: OutOption = Path("results"),
    float32: Annotated[bool, typer.Option("--float32", help="The predictive law: its float "
                                          "build on the M4's FPU.")] = False,
) -> None:
    """Processor in the loop: the integer step cross-compiled for a Cortex-M4 and run under
    QEMU on the simulation's samples (bit for bit), or the predictive law's double step in a
    closed loop on the target (1e-9 relative); flash, RAM, stack, instructions per step.
    Exit 1 on a mismatch."""
    from sdtrack.deploy.pil import cross_tools, run_pil
    from sdtrack.laws.registry import require
    from sdtrack.run.outdir import staged_output
    from sdtrack.run.results import atomic_write_text
    from sdtrack.validation import check_output_dir

    try:
        check_output_dir(out)
        with _progress(3, f"pil {scenario.name}") as step:
            run = _digital(scenario)
            require(run.controller, "pil")  # the law's refusal before the toolchain's
            _noiseless(run, "pil")
            cross_tools()
            step(f"scenario {run.name}")
            res = run_pil(run.controller, run.reference, run.x0, run.period, run.t_end,
                          plant=run.plant, arithmetic=run.arithmetic, title=run.name,
                          input_limits=run.input_limits, timing=run.timing, float32=float32,
                          truth=run.truth)
            step("cross-compiled the step and ran it under QEMU")
            name = f"{run.name}.pil.md"
            with staged_output(out) as stage:
                atomic_write_text(stage / name,
                                  f"# PIL: {run.name}\n\n```text\n{res.report()}\n```\n")
            step(f"wrote {name}")
    except (SdtrackError, OSError) as err:
        _fail(err)
    _say(res.report())
    _say(f"Wrote {name} to {out}")
    if not res.passed:
        _say("PIL FAILED: the target differs from the simulation")
        raise typer.Exit(code=1)
    _say("PIL passed (bit-true on the emulated Cortex-M4)" if res.fixed_point else
         f"PIL passed (within {res.tolerance:g} relative, {res.real}, on the emulated "
         "Cortex-M4)")
