"""What the benchmarks measure with: clocks over jitted programs, a compiled chunk's timing and
costs (HLO counts, XLA's estimate, the roofline), device traces, and the machine's name."""

from __future__ import annotations

import collections
import glob
import gzip
import os
import platform
import re
import time
from typing import Callable, Sequence

import jax

from ldsc_jax.bench import hlo_stats
from ldsc_jax.host import cpu_fields


def device_name() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '')}".rstrip(":")


def host() -> str:
    """The host's processor and core count (the backend line names JAX's devices)."""
    from ldsc_jax.sweeps.pool import usable_cores
    return f"{_cpu_model()}, {usable_cores()} cores"


def _cpu_model() -> str:
    return cpu_fields().get("model name") or platform.processor() or platform.machine()


def time_fn(fn: Callable, *args, repeats: int = 3) -> tuple[float, float]:
    """(compile+first-run seconds, best steady-state seconds) of a jitted fn."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return first, best


def interleaved(timers: Sequence[Callable[[], float]], rounds: int) -> list[list[float]]:
    """Each timer's seconds over `rounds` rounds; round r calls every timer once, from timer r mod n on."""
    seconds = [[] for _ in timers]
    for r in range(rounds):
        for i in range(len(timers)):
            k = (r + i) % len(timers)
            seconds[k].append(timers[k]())
    return seconds


def one_after_another(timed: Sequence[dict], count: int, sums: Sequence[str], counts: Sequence[str] = ()) -> dict:
    """The `sums` (and the integer `counts`) of `count` runs one after another, from the `timed`
    rows of the first of them: their totals, scaled by count / len(timed) when only some were
    timed (an estimate from their mean)."""
    scale = count / len(timed)
    total = {k: scale * sum(r[k] for r in timed) for k in sums}
    return {**total, **{k: round(scale * sum(r[k] for r in timed)) for k in counts}}


def chunk_timing(trainer, repeats: int = 2, profile_dir: str | None = None, hlo_path: str | None = None) -> dict:
    """Compile seconds, the compiled chunk's HLO instruction count, and its best ms per env step;
    with `profile_dir`, also a summary of one more chunk's device trace (`device_trace_summary`);
    with `hlo_path`, the compiled chunk's HLO text is written there (gzipped)."""
    state = trainer.init(jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    compiled = trainer.chunk_program()
    compile_s = time.perf_counter() - t0
    if hlo_path:
        save_hlo(hlo_path, compiled.as_text())
    state, _ = compiled(state, trainer.problems)          # warm up (and leave the all-zero first chunk)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, _ = compiled(state, trainer.problems)
        jax.block_until_ready(state.env_steps)
        best = min(best, time.perf_counter() - t0)
    trace = None
    if profile_dir:
        with jax.profiler.trace(profile_dir):
            state, _ = compiled(state, trainer.problems)
            jax.block_until_ready(state.env_steps)
        trace = device_trace_summary(profile_dir, trainer.chunk_steps)
    row = dict(compile_s=compile_s, **hlo_counts(compiled.as_text()), ms_per_step=best / trainer.chunk_steps * 1e3,
               trace=trace, device=device_name())
    add_roofline(row, trainer.n_seeds // trainer.devices)
    return row


def hlo_counts(text: str) -> dict:
    """`hlo_stats.hlo_counts`, or what it could count: a benchmark keeps its timings whatever
    HLO a backend prints."""
    try:
        return hlo_stats.hlo_counts(text, top=12)
    except Exception as err:
        return dict(hlo_ops=text.count(" = "), fusions=text.count(" fusion("), hlo_error=repr(err)[:200])


def cost_per_seed_step(compiled, seeds: int) -> dict:
    """XLA's estimate of the FLOPs and bytes accessed of one step of the compiled chunk, per seed
    (a roofline's inputs). XLA's cost model counts a loop's body once: the chunk's scan body is
    one env step, and the physics substeps and solver iterations inside it are counted once each
    (an undercount of the physics, a small share of the FLOPs)."""
    try:
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, (list, tuple)) else cost
        return dict(flops_per_seed_step=cost.get("flops", 0.0) / seeds,
                    bytes_per_seed_step=cost.get("bytes accessed", 0.0) / seeds)
    except Exception as err:         # not every backend reports costs
        return dict(flops_per_seed_step=None, bytes_per_seed_step=None, cost_error=repr(err)[:200])


def add_roofline(row: dict, elements_per_device: int) -> None:
    """The step's FLOPs and bytes per element from the HLO (`hlo_stats.step_cost`: every loop
    expanded, in-place updates counted at their size) and, on a card in `hlo_stats.PEAKS`, the
    roofline of the measured step."""
    if not row.get("step_bytes"):
        return
    row.update(elements_per_device=elements_per_device,
               hlo_flops_per_element_step=row["step_flops"] / elements_per_device,
               hlo_bytes_per_element_step=row["step_bytes"] / elements_per_device)
    row["roofline"] = hlo_stats.roofline(row["ms_per_step"], elements_per_device, row["hlo_flops_per_element_step"],
                                         row["hlo_bytes_per_element_step"], row.get("device", ""))


def save_hlo(path: str, text: str) -> None:
    """A compiled program's HLO text at `path` (gzipped if it ends in .gz), its folder made."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with (gzip.open if path.endswith(".gz") else open)(path, "wt") as f:
        f.write(text)


def device_trace_summary(trace_dir: str, steps: int, top: int = 25) -> dict | None:
    """Per env step, from the device planes of a jax.profiler trace: events per line, kernel time
    per line, and the `top` kernel names by kernel time (digits folded, so that the copies of one
    fusion count together) with their count. None when the trace has no device plane (CPU)."""
    from jax.profiler import ProfileData
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True))
    if not files:
        return None
    events, busy = {}, {}
    by_name = collections.defaultdict(lambda: [0, 0.0])
    for plane in ProfileData.from_file(files[-1]).planes:
        if not plane.name.startswith("/device:"):
            continue
        for line in plane.lines:
            n, t = 0, 0.0
            for e in line.events:
                n += 1
                t += e.duration_ns
                entry = by_name[re.sub(r"[._]?\d+", "#", e.name)[:80]]
                entry[0] += 1
                entry[1] += e.duration_ns
            if n:
                key = f"{plane.name} | {line.name}"
                events[key], busy[key] = n / steps, t / steps / 1e3
    if not events:
        return None
    ranked = sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]
    return dict(events_per_step=events, device_us_per_step=busy,
                top_kernels=[dict(name=k, per_step=c / steps, us_per_step=t / steps / 1e3) for k, (c, t) in ranked])
