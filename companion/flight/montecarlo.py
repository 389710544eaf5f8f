# Charter: `montecarlo` as a study: flights cut into blocks with their own random streams,
# blocks grouped into chunks for the batch simulator, chunks handed to an executor (this
# process, a process pool, a Dask cluster), and the blocks' summaries merged in block order.
# The only module that starts workers or talks to a scheduler.
"""Many flights of one scenario, on one core, a pool, or a cluster, with the same answer.

A flight belongs to a block of :data:`BLOCK` flights; block ``b`` draws from
``numpy.random.SeedSequence(seed).spawn(n)[b]`` (built directly as
``SeedSequence(seed, spawn_key=(b,))``), its flights first, then its camera samples, so a
flight's numbers depend only on the seed and its place in the study. A chunk is a run of
blocks flown together by :func:`companion.core.batch.fly_batch`; it returns each block's
summary, and the summaries are merged in block order. So the statistics are the same to the
last bit whatever the chunk size, the number of workers or the executor; memory holds the
chunks in flight and the histograms, never every flight.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import as_completed as futures_completed
from dataclasses import dataclass, field

import numpy as np

from companion.core.batch import fly_batch
from companion.core.flight_model import (
    Dispersion,
    FlightModel,
    FlightParams,
    SampleDraws,
    draw_flights,
)
from companion.core.reference import OUTCOMES
from companion.core.summary import Stat

#: flights per random block (part of the random stream's definition, like the seed)
BLOCK = 256
#: blocks per chunk by default: 10,240 flights a batch
CHUNK_BLOCKS = 40
#: statistics of the completed flights, in the order of the JSON
STAT_KEYS = ("final_clearance_m", "final_heading_deg", "min_clearance_m", "time_s", "segments")


@dataclass(frozen=True)
class Study:
    """What every chunk needs (it is pickled to the workers)."""

    model: FlightModel
    disp: Dispersion
    runs: int
    seed: int

    @property
    def n_blocks(self) -> int:
        return -(-self.runs // BLOCK)

    def block_size(self, b: int) -> int:
        return min(BLOCK, self.runs - b * BLOCK)


@dataclass
class Summary:
    """The study's statistics so far (completed flights only, failures by reason)."""

    runs: int = 0
    completed: int = 0
    stats: dict = field(default_factory=lambda: {k: Stat() for k in STAT_KEYS})
    failures: Counter = field(default_factory=Counter)

    @classmethod
    def of_flights(cls, res, rows) -> Summary:
        outcome = res.outcome[rows]
        done = outcome == OUTCOMES.index("completed")
        values = {"final_clearance_m": res.final_clearance_m[rows][done],
                  "final_heading_deg": np.degrees(res.final_heading_rad[rows][done]),
                  "min_clearance_m": res.min_clearance_m[rows][done],
                  "time_s": res.end_t_s[rows][done],
                  "segments": res.segments[rows][done].astype(float)}
        failures = Counter({OUTCOMES[k]: int(c) for k, c in
                            zip(*np.unique(outcome[~done], return_counts=True), strict=True)})
        return cls(len(outcome), int(done.sum()), {k: Stat.of(v) for k, v in values.items()},
                   failures)

    def merge(self, other: Summary) -> None:
        self.runs += other.runs
        self.completed += other.completed
        for k in STAT_KEYS:
            self.stats[k].merge(other.stats[k])
        self.failures.update(other.failures)

    def to_json(self, seed: int) -> dict:
        return {"runs": self.runs, "seed": seed,
                "completed_fraction": self.completed / self.runs if self.runs else math.nan,
                **{k: self.stats[k].to_json() for k in STAT_KEYS},
                "failures": dict(sorted(self.failures.items()))}


@dataclass
class ChunkResult:
    first_block: int
    blocks: list                       # Summary per block, in order
    tracks: list | None = None         # the first flights' tracks (chunk 0 only)


def block_rng(seed: int, b: int) -> np.random.Generator:
    """Block b's generator: SeedSequence(seed).spawn(...)[b]."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(b,))))


def run_chunk(study: Study, first_block: int, n_blocks: int, keep_tracks: int = 0) -> ChunkResult:
    """Fly blocks first_block .. first_block + n_blocks - 1 together."""
    model, disp = study.model, study.disp
    rngs, sizes, parts = [], [], []
    for b in range(first_block, first_block + n_blocks):
        rng, size = block_rng(study.seed, b), study.block_size(b)
        parts.append(draw_flights(model, disp, rng, size))
        rngs.append(rng)
        sizes.append(size)
    noise = bool(model.noise_rad or disp.bearing_noise_rad)
    drop = bool(model.dropout or disp.dropout)
    draws = SampleDraws(rngs, sizes, model.window, noise, drop)
    res = fly_batch(model, disp, FlightParams.concat(parts), draws, keep_tracks=keep_tracks)
    bounds = np.cumsum([0] + sizes)
    blocks = [Summary.of_flights(res, slice(a, b))
              for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return ChunkResult(first_block, blocks, res.tracks)


def chunks(study: Study, chunk_blocks: int) -> list[tuple[int, int]]:
    """(first block, blocks) of every chunk."""
    return [(b, min(chunk_blocks, study.n_blocks - b))
            for b in range(0, study.n_blocks, chunk_blocks)]


class _Ordered:
    """Merges block summaries in block order as chunks arrive in any order."""

    def __init__(self):
        self.summary = Summary()
        self._next = 0
        self._waiting: dict[int, ChunkResult] = {}
        self.tracks = None

    def add(self, chunk: ChunkResult) -> None:
        if chunk.tracks is not None and chunk.first_block == 0:
            self.tracks = chunk.tracks
        self._waiting[chunk.first_block] = chunk
        while self._next in self._waiting:
            c = self._waiting.pop(self._next)
            for block in c.blocks:
                self.summary.merge(block)
            self._next += len(c.blocks)


def run_study(study: Study, workers: int | None = None, scheduler: str | None = None,
              chunk_blocks: int = CHUNK_BLOCKS, keep_tracks: int = 0,
              progress=None, client=None) -> tuple[Summary, list | None]:
    """Fly the study and merge its statistics.

    Parameters
    ----------
    workers : int, optional
        Processes of a local pool (None: the CPU count); 1, or a study of one chunk: this
        process.
    scheduler : str, optional
        A Dask scheduler's address (``tcp://HOST:8786``): the chunks go to its workers.
    client : dask.distributed.Client, optional
        An existing Dask client (tests hand a LocalCluster's); takes the place of scheduler.
    chunk_blocks : int
        Blocks (of BLOCK flights) per chunk.
    keep_tracks : int
        Keep the tracks of the first this many flights (for the plot's fan).
    progress : callable(n_flights), optional
        Called as chunks finish.
    """
    todo = chunks(study, max(1, chunk_blocks))
    merged = _Ordered()

    def done(chunk: ChunkResult) -> None:
        merged.add(chunk)
        if progress is not None:
            progress(sum(b.runs for b in chunk.blocks))

    def args(first, n):
        return study, first, n, keep_tracks if first == 0 else 0

    if client is not None or scheduler is not None:
        _run_dask(todo, args, done, scheduler, client)
    else:
        workers = workers or os.cpu_count() or 1
        if workers <= 1 or len(todo) <= 1:
            for first, n in todo:
                done(run_chunk(*args(first, n)))
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                _bounded(todo, lambda first, n: pool.submit(run_chunk, *args(first, n)),
                         futures_completed, 2 * workers, done)
    return merged.summary, merged.tracks


def _bounded(todo, submit, completed, limit: int, done) -> None:
    """Submit the chunks with at most ``limit`` in flight; hand each result to done."""
    pending = list(todo)
    running = [submit(*pending.pop(0)) for _ in range(min(limit, len(pending)))]
    while running:
        finished = next(iter(completed(running)))
        running.remove(finished)
        done(finished.result())
        if pending:
            running.append(submit(*pending.pop(0)))


def _run_dask(todo, args, done, scheduler, client) -> None:
    from companion.errors import ConfigError
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--scheduler", "needs the cluster extra: pip install "
                          "'beacon-companion[cluster]'") from None
    own = client is None
    if own:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError("--scheduler", f"no Dask scheduler at {scheduler} ({exc})",
                              scheduler) from None
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        _bounded(todo, lambda first, n: client.submit(run_chunk, *args(first, n), pure=False),
                 lambda fs: as_completed(fs), 2 * n_workers, done)
    finally:
        if own:
            client.close()
