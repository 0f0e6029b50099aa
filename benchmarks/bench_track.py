"""Speed of `spinemocap track` against the decode floor, all from one run; prints Markdown tables.

    python benchmarks/bench_track.py --half SESSION --frames 200 --paper SESSION --paper-frames 40 \\
        --jobs 1 2 --compare-off --memory 1000

For each resolution (``half`` 1224×800 and ``paper`` 2448×1600, 6 cameras) the benchmark tracks
the same frames as an image session (PNG) and as an MPEG-4 video session (mp4v): the session
given (or rendered with ``spinemocap synth``, PNG) and the other format written from it, once,
into ``--work``. Per session and ``--jobs`` it prints

* **decode only**: the time to read every frame-set (the session reader, one thread);
* **whole pipeline**: the wall time of ``run_track`` (setup — colour learning, the tape-scale
  check, worker start-up — included), frame-sets/s and its ratio to the decode time;
* the CPU time the run used (this process and its workers), its ratio to the decode's CPU time
  (what the ratio of wall times would be on a machine of one's own) and its share of the wall
  time — on a shared machine a run gets less than its cores, and ``--jobs 2`` can only scale with
  a free core; the main thread's CPU per frame-set (``--jobs 1``: the stages, not the reader thread);
* the serial set-up (colour learning, the tape-scale check) and a worker's start-up CPU;
* the median of each stage per frame-set (the track's own per-frame timings), and the 3D stages'
  rate (candidates + edges + fit);

``--compare-off`` adds, in the same run, ``--jobs 1`` with every ``[speed]`` shortcut off (the
library before issue 21 has no ``[speed]`` table: the script then runs without it). ``--memory``
prints the peak RSS of a `spinemocap track` process on looped videos of the half session;
``--stage-cpu N`` the CPU time of each stage (main thread, frames decoded beforehand) with the
shortcuts on and off — the comparison that the machine's load does not blur. ``--dask N …`` adds
rows run by the Dask executor on a ``distributed.LocalCluster`` of N single-threaded worker
processes (started and closed per row; the same chunks as ``--jobs``).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from spinemocap.config import TrackConfig, resolve_config
from spinemocap.io.session import open_session
from spinemocap.tracking import run_track

STAGES = ("detect", "candidates", "edges", "grey", "fit")
OFF = {"roi": False, "skip_lp": False, "grey_on_demand": False, "reader_thread": False}


def machine() -> str:
    try:
        load = ", load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        load = ""
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}{load}"


def rendered(root: Path, preset: str, n_frames: int) -> Path:
    from spinemocap.synth import make_capture

    session = root / f"{preset}-images-{n_frames}"
    if not (session / "calibration.toml").exists():
        make_capture(session, preset=preset, n_frames=n_frames, seed=1)
    return session


def is_video(session: Path) -> bool:
    return (session / "videos").is_dir()


def counterpart(source: Path, root: Path, n_frames: int) -> Path:
    """The other format of ``source``'s first ``n_frames``: PNG folders from a video, mp4v from images."""
    kind = "images" if is_video(source) else "video"
    target = root / f"{source.name}-as-{kind}-{n_frames}"
    if (target / "calibration.toml").exists():
        return target
    partial = target.with_name(target.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    shutil.copy(source / "calibration.toml", partial / "calibration.toml")
    with open_session(source) as s:
        n = min(n_frames, s.n_frames)
        rate = float(s.fps or 100.0)
        writers: list[Any] = []
        if kind == "video":
            (partial / "videos").mkdir()
            writers = [cv2.VideoWriter(str(partial / "videos" / f"{cam.name}.mp4"), cv2.CAP_FFMPEG,
                                       cv2.VideoWriter.fourcc(*"mp4v"), rate, cam.size_px, []) for cam in s.rig]
        for index, images in s.iter_frames(range(n)):
            for c, (cam, image) in enumerate(zip(s.rig, images, strict=True)):
                bgr = cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2BGR)
                if kind == "video":
                    writers[c].write(bgr)
                else:
                    folder = partial / "images" / cam.name
                    folder.mkdir(parents=True, exist_ok=True)
                    cv2.imwrite(str(folder / f"{index:06d}.png"), bgr)
        for writer in writers:
            writer.release()
    partial.rename(target)
    return target


def decode_s(session: Path, n_frames: int) -> tuple[float, float]:
    """Wall and CPU seconds (every thread of this process: FFmpeg decodes in its own) to read the frames."""
    with open_session(session) as s:
        t0, c0 = time.perf_counter(), _self_cpu_s()
        for _ in s.iter_frames(range(min(n_frames, s.n_frames))):
            pass
        return time.perf_counter() - t0, _self_cpu_s() - c0


def _self_cpu_s() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    return me.ru_utime + me.ru_stime


def cpu_s() -> float:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def track_row(session: Path, n_frames: int, jobs: int, work: Path, *, off: bool, dask: bool = False) -> dict[str, Any]:
    """One ``run_track``; ``dask``: on a fresh ``distributed.LocalCluster`` of ``jobs`` single-threaded
    worker processes (its start-up and shut-down are in the CPU, not the wall time: the workers'
    CPU is counted once they have exited)."""
    options: dict[str, Any] = {"jobs": jobs, "frames": {"start": 0, "stop": n_frames}}
    if off and "speed" in TrackConfig.model_fields:
        options["speed"] = OFF
    c0 = cpu_s()
    cluster = None
    if dask:
        from distributed import LocalCluster

        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None)
        options.update(executor="dask", scheduler=cluster.scheduler_address)
    config = resolve_config(options)
    t0, m0 = time.perf_counter(), time.thread_time()
    try:
        track = run_track(session, work / f"bench-{session.name}-{jobs}-{int(off)}-{int(dask)}.npz", config,
                          restart=True)
        wall, main_cpu = time.perf_counter() - t0, time.thread_time() - m0
    finally:
        if cluster is not None:
            cluster.close()
    cpu = cpu_s() - c0
    medians = {k: float(np.nanmedian([f.timings_s.get(k, np.nan) for f in track.meta.frames]))
               if any(k in f.timings_s for f in track.meta.frames) else 0.0 for k in STAGES}
    skipped = sum(1 for f in track.meta.frames if f.diagnostics.get("lp_status") == "skipped")
    return {"jobs": jobs, "off": off, "dask": dask, "wall": wall, "cpu": cpu, "main_cpu": main_cpu, "n": len(track.frames),
            "medians": medians,
            "failed": len(track.failed_frames), "skipped": skipped}


def startup_cpu_s() -> float:
    """CPU seconds of a new interpreter that imports what a worker process imports (spawn start-up)."""
    code = ("import spinemocap.tracking, spinemocap.stages.fit.fitter, spinemocap_detectors.dots, "
            "spinemocap_mrf.variants; from spinemocap.plugin.registry import Registry; Registry.load()")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", code], check=True)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def setup_s(session: Path, n_frames: int) -> tuple[float, float]:
    """Wall and main-thread CPU seconds of the serial set-up before any frame is tracked: colour
    learning and the tape-scale check (the parent does them before the workers start)."""
    from spinemocap.io.layout_file import resolve_layout
    from spinemocap.plugin.registry import Registry
    from spinemocap.tracking import check_session_tape_scale, session_tape_detector

    config = resolve_config({"frames": {"start": 0, "stop": n_frames}})
    registry = Registry.load()
    frames = list(range(n_frames))
    t0, c0 = time.perf_counter(), time.thread_time()
    detector, _ = session_tape_detector(session, config, frames, registry)
    layout = resolve_layout(config.layout, rows=config.rows, layouts=registry.layouts)
    check_session_tape_scale(session, config, frames, layout, registry, tape_detector=detector)
    return time.perf_counter() - t0, time.thread_time() - c0


def table(name: str, session: Path, n_frames: int, jobs: list[int], compare_off: bool, work: Path,
          dask: Sequence[int] = ()) -> list[str]:
    decode, decode_cpu = decode_s(session, n_frames)
    setup_wall, setup_cpu = setup_s(session, n_frames)
    rows = [track_row(session, n_frames, j, work, off=False) for j in jobs]
    rows += [track_row(session, n_frames, n, work, off=False, dask=True) for n in dask]
    if compare_off:
        rows.append(track_row(session, n_frames, 1, work, off=True))
    n = rows[0]["n"]
    lines = [f"#### {name}: {n} frame-sets, decode only {decode:.1f} s wall ({n / decode:.1f} frame-sets/s), "
             f"{decode_cpu:.1f} s CPU", "",
             f"Serial set-up (colour learning, tape-scale check): {setup_wall:.1f} s wall, {setup_cpu:.1f} s CPU; "
             f"a worker's start-up (imports, plugins): {startup_cpu_s():.1f} s CPU.", "",
             "| run | wall s | frame-sets/s | × decode | CPU s | CPU × decode | CPU/wall | main-thread CPU ms/frame-set | " + " | ".join(f"{s} ms" for s in STAGES)
             + " | 3D stages frames/s | LP skipped | failed |",
             "|---|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(STAGES) + "---:|---:|---:|"]
    for r in rows:
        m = r["medians"]
        three_d = m["candidates"] + m["edges"] + m["fit"]
        label = (f"Dask LocalCluster, {r['jobs']} workers" if r["dask"] else f"--jobs {r['jobs']}") + (
            ", [speed] off" if r["off"] else "")
        lines.append(f"| {label} | {r['wall']:.1f} | {r['n'] / r['wall']:.2f} | {r['wall'] / decode:.1f} | "
                     f"{r['cpu']:.1f} | {r['cpu'] / max(decode_cpu, 1e-9):.1f} | {r['cpu'] / r['wall']:.2f} | "
                     + (f"{1e3 * r['main_cpu'] / r['n']:.0f} | " if r["jobs"] == 1 and not r["dask"] else "– | ")
                     + " | ".join(f"{1e3 * m[s]:.1f}" for s in STAGES)
                     + f" | {1 / three_d:.0f} | {r['skipped']} | {r['failed']} |")
    return lines


def stage_cpu(session: Path, n_frames: int, *, off: bool) -> tuple[dict[str, float], float]:
    """Median main-thread CPU ms of each stage and the mean per frame-set, frames decoded beforehand.

    The pipeline's stage clock reads ``time.perf_counter``; here it reads ``time.thread_time``
    instead, so each stage's time is the CPU it used, whatever else runs on the machine.
    """
    import types

    import spinemocap.pipeline as pipeline_module
    from spinemocap.plugin.registry import Registry
    from spinemocap.tracking import _session_pipeline, session_tape_detector

    options: dict[str, Any] = {"speed": OFF} if off and "speed" in TrackConfig.model_fields else {}
    config = resolve_config(options)
    registry = Registry.load()
    detector, _ = session_tape_detector(session, config, list(range(n_frames)), registry)
    pipe = _session_pipeline(session, config, registry, tape_detector=detector)
    with open_session(session) as s:
        frames = [s.read_frame(i) for i in range(min(n_frames, s.n_frames))]
    clock = pipeline_module.time
    pipeline_module.time = types.SimpleNamespace(perf_counter=time.thread_time)  # type: ignore[assignment]
    try:
        memory = pipe.new_memory() if hasattr(pipe, "new_memory") else None
        previous = None
        records = []
        start = time.thread_time()
        for index, images in enumerate(frames):
            result = pipe.run(index, images, previous, memory) if memory is not None else pipe.run(index, images, previous)
            previous = result.fit if result.fit is not None else previous
            records.append(result.timings_s)
        total = time.thread_time() - start
    finally:
        pipeline_module.time = clock
    medians = {k: 1e3 * float(np.median([r.get(k, 0.0) for r in records])) for k in STAGES}
    return medians, 1e3 * total / len(frames)


def stage_cpu_table(session: Path, n_frames: int) -> list[str]:
    lines = [f"#### main-thread CPU per stage, {n_frames} frame-sets of {session.name} decoded beforehand, one chunk", "",
             "| run | " + " | ".join(f"{s} ms" for s in STAGES) + " | mean per frame-set ms | frame-sets per CPU-s |",
             "|---|" + "---:|" * (len(STAGES) + 2)]
    for off in (False, True):
        medians, mean = stage_cpu(session, n_frames, off=off)
        lines.append(f"| {'[speed] off' if off else 'default'} | " + " | ".join(f"{medians[s]:.1f}" for s in STAGES)
                     + f" | {mean:.0f} | {1e3 / mean:.1f} |")
    return lines


def looped_video_session(source: Path, n_frames: int, root: Path) -> Path:
    """A session whose mp4v videos loop the source's frames up to ``n_frames``."""
    target = root / f"loop-{source.name}-{n_frames}"
    if (target / "calibration.toml").exists():
        return target
    (target / "videos").mkdir(parents=True)
    shutil.copy(source / "calibration.toml", target / "calibration.toml")
    with open_session(source) as s:
        n = min(s.n_frames, 100)
        for c, cam in enumerate(s.rig):  # one camera's frames at a time: ~0.3 GB, not 1.8
            frames = [s.read_frame(i)[c] for i in range(n)]
            writer = cv2.VideoWriter(str(target / "videos" / f"{cam.name}.mp4"), cv2.CAP_FFMPEG,
                                     cv2.VideoWriter.fourcc(*"mp4v"), 100.0, cam.size_px, [])
            for i in range(n_frames):
                k = i % (2 * n - 2)  # back and forth: the motion stays continuous
                writer.write(cv2.cvtColor(frames[k if k < n else 2 * n - 2 - k], cv2.COLOR_RGB2BGR))
            writer.release()
            del frames
    return target


# VmHWM, the peak RSS of this process's own memory: ru_maxrss would start from the benchmark
# process's RSS at the fork (Linux carries it over the exec), so a benchmark holding frames
# would be measured instead of the track command
_CHILD = """
import sys
from spinemocap.cli.main import run
code = run(sys.argv[1:])
hwm = [line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM:")]
print(hwm[0], file=sys.stderr)
sys.exit(code)
"""


def peak_rss_mb(session: Path, out: Path) -> tuple[float, float]:
    """Peak RSS (MB) and wall time of one `spinemocap track` run in its own process."""
    cmd = [sys.executable, "-c", _CHILD, "track", str(session), "-o", str(out), "-q", "--restart"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return int(done.stderr.strip().splitlines()[-1]) / 1024.0, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--half", type=Path, help="a 1224×800 session (images or video); default: render one")
    parser.add_argument("--paper", type=Path, help="a 2448×1600 session (images or video); default: render one")
    parser.add_argument("--frames", type=int, default=200, help="frame-sets of the half sessions")
    parser.add_argument("--paper-frames", type=int, default=40, help="frame-sets of the paper sessions")
    parser.add_argument("--resolutions", nargs="*", default=["half", "paper"], choices=["half", "paper"])
    parser.add_argument("--formats", nargs="*", default=["video", "images"], choices=["video", "images"])
    parser.add_argument("--jobs", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--compare-off", action="store_true", help="also --jobs 1 with every [speed] shortcut off")
    parser.add_argument("--dask", type=int, nargs="*", default=[], metavar="N",
                        help="also rows on a Dask LocalCluster of N single-threaded worker processes")
    parser.add_argument("--memory", type=int, nargs="*", default=[], help="session lengths for the RSS table")
    parser.add_argument("--stage-cpu", type=int, default=0, metavar="N",
                        help="also the CPU of each stage on N frame-sets of the half session, [speed] on and off")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "spinemocap-bench-track")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    print(f"machine: {machine()}\n")
    sources = {"half": (args.half, args.frames), "paper": (args.paper, args.paper_frames)}
    half_source: Path | None = None
    for name in args.resolutions:
        given, n_frames = sources[name]
        source = given if given is not None else rendered(args.work, name, n_frames)
        half_source = source if name == "half" else half_source
        other = counterpart(source, args.work, n_frames)
        for session in sorted((source, other), key=is_video, reverse=True):
            if ("video" if is_video(session) else "images") not in args.formats:
                continue
            with open_session(session) as s:
                w, h = s.rig[0].size_px
                kind = "MPEG-4 video" if is_video(session) else "PNG images"
                label = f"{w}×{h} × {len(s.rig)} cameras, {kind}"
            for line in table(label, session, n_frames, args.jobs, args.compare_off, args.work, args.dask):
                print(line, flush=True)
            print(flush=True)
    if args.stage_cpu:
        source = half_source if half_source is not None else (args.half or rendered(args.work, "half", args.frames))
        for line in stage_cpu_table(source, args.stage_cpu):
            print(line, flush=True)
        print(flush=True)
    if args.memory:
        source = half_source if half_source is not None else (args.half or rendered(args.work, "half", args.frames))
        print("#### peak RSS of `spinemocap track` (looped mp4v videos of the half session)\n")
        print("| frames | peak RSS MB | wall s |")
        print("|---:|---:|---:|")
        for n in args.memory:
            looped = looped_video_session(source, n, args.work)
            rss, wall = peak_rss_mb(looped, args.work / f"mem-{n}.npz")
            print(f"| {n} | {rss:.0f} | {wall:.0f} |", flush=True)


if __name__ == "__main__":
    main()
