"""``spinemocap benchmark paper``: regenerate the paper's tables on synthetic captures."""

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
) -> None:
    """Occlusion table, 1/2/3-plane baselines, MoSh-style fit and ours, beside the paper's numbers."""
    from spinemocap.compare.paper import run_paper_benchmark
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
    results = run_paper_benchmark(work, preset=preset, n_frames=frames, seed=seed, motion=motion, occlusion=names,
                                  track=track, config_values=config_values, reuse=reuse,
                                  progress=lambda msg: typer.echo(f"… {msg}", err=True))
    image_dir = (docs.parent / "img") if docs is not None else (work / "img")
    plot_error_over_time(results, image_dir / IMG_TIME)
    plot_error_by_visibility(results, image_dir / IMG_VIS)
    command = (f"spinemocap benchmark paper --frames {frames} --preset {preset} --motion {motion} --seed {seed}"
               + ("" if track else " --no-track") + (f" --mrf {mrf}" if mrf else ""))
    text = markdown(results, image_dir="img", command=command)
    typer.echo(text)
    write_text_atomic(work / "paper_results.json", json.dumps(results.to_dict(), indent=2, allow_nan=True))
    write_text_atomic(work / "paper_tables.md", text)
    if docs is not None:
        write_docs_section(docs, text)
        typer.echo(f"wrote the tables into {docs} and plots into {image_dir}")
    typer.echo(f"wrote {work / 'paper_results.json'} and {work / 'paper_tables.md'} "
               f"({time.perf_counter() - t0:.0f} s)")


def register(app: typer.Typer) -> None:
    app.add_typer(benchmark_app, name="benchmark")
