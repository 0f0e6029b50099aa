"""``spinemocap benchmark paper`` (the paper's tables) and ``spinemocap benchmark conditions``."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

benchmark_app = typer.Typer(help="Benchmarks that reproduce published experiments.", no_args_is_help=True)


@benchmark_app.command("paper")
def paper(
    work: Annotated[Path, typer.Option(help="Folder for captures, tracks and results.")] = Path("benchmark-paper"),
    frames: Annotated[int, typer.Option(help="Frames per capture (100 Hz).")] = 30,
    preset: Annotated[str, typer.Option(help="Rig preset: small or paper.")] = "small",
    motion: Annotated[str, typer.Option(help="Motion of the synthetic subject.")] = "hip-circles",
    seed: Annotated[int, typer.Option(help="Seed of the captures.")] = 0,
    occlusion: Annotated[str, typer.Option(help="Comma-separated occlusion presets.")] = "none,moderate,heavy",
    track: Annotated[bool, typer.Option("--track/--no-track", help="Run the pipeline for the 'ours' columns.")
                     ] = True,
    mrf: Annotated[str | None, typer.Option(help="MRF variant for tracking.")] = None,
    docs: Annotated[Path | None, typer.Option(
        help="Write the tables into this benchmarks.md (section between the paper-table markers) and the "
             "plots into its img/ folder.")] = None,
    reuse: Annotated[bool, typer.Option("--reuse/--rerender", help="Reuse captures made with the same settings.")
                     ] = True,
    realistic: Annotated[bool, typer.Option(
        "--realistic/--no-realistic", help="Also the anny-body experiments: MoSh with a body model, planes, tape.")
                         ] = True,
    realistic_motions: Annotated[str, typer.Option(help="Comma-separated motions of the anny captures.")
                                 ] = "forward-bend,extension",
    realistic_frames: Annotated[int, typer.Option(help="Frames per anny capture.")] = 20,
    realistic_rate_hz: Annotated[float, typer.Option(help="Frame rate of the anny captures (spans the motion).")
                                 ] = 10.0,
    mosh_frames: Annotated[int, typer.Option(help="Frames the MoSh-style fit uses, evenly spaced.")] = 5,
    mosh_adam: Annotated[int, typer.Option(help="Adam iterations of the MoSh-style fit.")] = 120,
    mosh_lbfgs: Annotated[int, typer.Option(help="L-BFGS iterations of the MoSh-style fit.")] = 30,
) -> None:
    """Occlusion table, 1/2/3-plane baselines, MoSh-style fit and ours, beside the paper's numbers."""
    from spinemocap.compare.paper import run_paper_benchmark
    from spinemocap.compare.paper_realistic import BEGIN as REAL_BEGIN
    from spinemocap.compare.paper_realistic import END as REAL_END
    from spinemocap.compare.paper_realistic import SECTION as REAL_SECTION
    from spinemocap.compare.paper_realistic import markdown_realistic
    from spinemocap.compare.tables import (
        IMG_TIME,
        IMG_VIS,
        markdown,
        plot_error_by_visibility,
        plot_error_over_time,
        write_docs_section,
    )
    from spinemocap.io.atomic import write_text_atomic
    from spinemocap.io.outputs import check_output_dir, check_output_file

    check_output_dir(work, option="--work")
    if docs is not None:
        check_output_file(docs, option="--docs")
    t0 = time.perf_counter()
    config_values = {"mrf": mrf} if mrf else {}
    names = tuple(o.strip() for o in occlusion.split(",") if o.strip())
    real = None
    if realistic:
        from spinemocap.errors import UsageError
        from spinemocap.synth import MOTIONS

        motions = tuple(m.strip() for m in realistic_motions.split(",") if m.strip())
        unknown = [m for m in motions if m not in MOTIONS]
        if unknown or not motions:
            raise UsageError(f"unknown motions {', '.join(unknown) or '(none)'}; choose from: {', '.join(MOTIONS)}")
        if realistic_frames < 1 or mosh_frames < 1 or realistic_rate_hz <= 0 or min(mosh_adam, mosh_lbfgs) < 0:
            raise UsageError("--realistic-frames, --mosh-frames and the rate must be positive, iterations >= 0")
        real = {"motions": motions, "n_frames": realistic_frames, "rate_hz": realistic_rate_hz,
                "mosh_frames": mosh_frames, "adam_iterations": mosh_adam, "lbfgs_iterations": mosh_lbfgs}
    results = run_paper_benchmark(work, preset=preset, n_frames=frames, seed=seed, motion=motion, occlusion=names,
                                  track=track, config_values=config_values, reuse=reuse, realistic=real,
                                  progress=lambda msg: typer.echo(f"… {msg}", err=True))
    image_dir = (docs.parent / "img") if docs is not None else (work / "img")
    plot_error_over_time(results, image_dir / IMG_TIME)
    plot_error_by_visibility(results, image_dir / IMG_VIS)
    command = (f"spinemocap benchmark paper --frames {frames} --preset {preset} --motion {motion} --seed {seed}"
               + ("" if track else " --no-track") + (f" --mrf {mrf}" if mrf else ""))
    text = markdown(results, image_dir="img", command=command)
    real_text = ""
    if realistic:
        real_command = (f"spinemocap benchmark paper --realistic-motions {realistic_motions} --realistic-frames "
                        f"{realistic_frames} --realistic-rate-hz {realistic_rate_hz:g} --mosh-frames {mosh_frames} "
                        f"--mosh-adam {mosh_adam} --mosh-lbfgs {mosh_lbfgs} --seed {seed}")
        real_text = markdown_realistic(results.realistic, command=real_command)
    typer.echo(text)
    if real_text:
        typer.echo(f"{REAL_SECTION}\n\n{real_text}")
    write_text_atomic(work / "paper_results.json", json.dumps(results.to_dict(), indent=2, allow_nan=True))
    write_text_atomic(work / "paper_tables.md", text + (f"\n{REAL_SECTION}\n\n{real_text}" if real_text else ""))
    if docs is not None:
        write_docs_section(docs, text)
        if real_text:
            write_docs_section(docs, real_text, begin=REAL_BEGIN, end=REAL_END, heading=REAL_SECTION,
                               intro="Regenerate with `spinemocap benchmark paper --docs docs/benchmarks.md`.")
        typer.echo(f"wrote the tables into {docs} and plots into {image_dir}")
    typer.echo(f"wrote {work / 'paper_results.json'} and {work / 'paper_tables.md'} "
               f"({time.perf_counter() - t0:.0f} s)")


@benchmark_app.command("conditions")
def conditions(
    work: Annotated[Path, typer.Option(help="Folder for captures and tracks.")] = Path("benchmark-conditions"),
    quick: Annotated[bool, typer.Option("--quick", help="The CI-sized matrix (a subset, 5 frames each).")] = False,
    frames: Annotated[int | None, typer.Option(help="Frames per condition (default 5 with --quick, else 20).")
                      ] = None,
    only: Annotated[str | None, typer.Option(help="Comma-separated condition names instead of the matrix.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of every capture.")] = 0,
    machine: Annotated[str, typer.Option(help="What the run used, for the docs.")] = "unstated machine",
    docs: Annotated[Path | None, typer.Option(
        help="Write the table into this benchmarks.md (between the conditions markers) and pictures into "
             "its img/ folder.")] = None,
    reuse: Annotated[bool, typer.Option("--reuse/--rerender", help="Reuse captures made with the same settings.")
                     ] = True,
    list_only: Annotated[bool, typer.Option("--list", help="List the conditions and exit.")] = False,
) -> None:
    """Track a matrix of capture conditions (one factor at a time from a reference, plus hard
    combinations) and print errors, completeness, labels, false points, failed frames and the
    error by number of cameras per condition."""
    from spinemocap.compare.tables import write_docs_section
    from spinemocap.evaluation.conditions import (
        BEGIN,
        END,
        SECTION,
        format_table,
        markdown,
        run_conditions,
        save_pictures,
        select_conditions,
    )
    from spinemocap.io.atomic import write_text_atomic

    chosen = select_conditions(quick=quick, only=tuple(n.strip() for n in (only or "").split(",") if n.strip()))
    if list_only:
        for c in chosen:
            typer.echo(f"{c.name:<26} {c.factor:<12} {c.changes}")
        return
    n_frames = frames if frames is not None else (5 if quick else 20)
    t0 = time.perf_counter()
    results = run_conditions(chosen, work, n_frames=n_frames, seed=seed, reuse=reuse,
                             progress=lambda msg: typer.echo(f"… {msg}", err=True))
    for line in format_table(results):
        typer.echo(line)
    command = ("spinemocap benchmark conditions" + (" --quick" if quick else "")
               + (f" --frames {frames}" if frames is not None else "") + (f" --only {only}" if only else "")
               + (f" --seed {seed}" if seed else ""))
    text = markdown(results, command=command, machine=machine, n_frames=n_frames)
    write_text_atomic(work / "conditions.md", text)
    write_text_atomic(work / "conditions.json", json.dumps([r.to_dict() for r in results], indent=1,
                                                           allow_nan=True, default=str))
    if docs is not None:
        pictures = save_pictures(results, docs.parent / "img")
        write_docs_section(docs, text, begin=BEGIN, end=END, heading=SECTION,
                           intro="Regenerate with `spinemocap benchmark conditions --docs docs/benchmarks.md`.")
        typer.echo(f"wrote the table into {docs} and {len(pictures)} pictures into {docs.parent / 'img'}")
    typer.echo(f"wrote {work / 'conditions.md'} and {work / 'conditions.json'} ({time.perf_counter() - t0:.0f} s)")


def register(app: typer.Typer) -> None:
    app.add_typer(benchmark_app, name="benchmark")
