"""Real-time clock: a fixed-step asyncio loop against absolute monotonic deadlines.

Each step ``k`` has the deadline ``t0 + k * dt`` on ``time.monotonic_ns()``. The clock sleeps
until ``spin`` before the deadline, letting the other tasks of the event loop (network receive)
run, then busy-waits the last stretch so the step begins within microseconds of its deadline.
Deadlines are absolute, so lateness never accumulates from step to step.

Why a timerfd: asyncio's own timers wait in ``epoll_wait``, whose timeout is whole milliseconds
(rounded up), and Python 3.11's selector turns some of them into one more millisecond
(``ceil(8.97) * 1e-3`` is 0.009000000000000001 s, which epoll rounds to 10 ms), so a sleep
overshoots by up to a millisecond or more. A Linux timerfd armed at the absolute wake instant
and watched by the event loop wakes with hrtimer precision instead, so the spin stretch, and
the CPU it burns, is a few hundred microseconds rather than two milliseconds, and a 1 kHz loop
can still sleep (docs/decisions.md#timerfd; bench/clock.py measures it).
``loop.call_at`` remains the portable fallback.

Why the raw system call: a time faker preloaded into the process (libfaketime, which the
multi-host test bed uses to give each site its own wall clock) intercepts
``timerfd_settime`` and shifts absolute instants even on a CLOCK_MONOTONIC it leaves alone,
so the first sleep never ends. The clock arms its timerfd through ``syscall(2)`` where the
call's number is known (x86-64, arm64), which no preloaded library sees.

Why an adaptive spin: the stretch must cover the sleep's overshoot (wake-up latency), which
depends on the machine and its load. The clock records how late each sleep woke and sets the
stretch to a high quantile of the recent overshoots plus a margin, bounded by ``spin_s``.

Units: seconds in configuration, integer nanoseconds for timestamps, microseconds only in the
statistics fields named ``*_us``.

    clock = FixedStepClock(ClockConfig(dt_s=0.01), start_wall_ns=agreed_ns, steps=2000)
    async with contextlib.aclosing(clock.ticks()) as ticks:
        async for k in ticks:
            outputs = site.step(k, inputs)
    log.info("clock %s", clock.stats().as_dict())
"""

from __future__ import annotations

import asyncio
import bisect
import ctypes
import math
import os
import platform
import sys
import time
from array import array
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import asdict, dataclass
from typing import Any, Protocol

from idhil.bridges.errors import IdhilError

# Upper edges of the lateness histogram bins, in microseconds; the last bin is open-ended.
LATENESS_BIN_EDGES_US: tuple[int, ...] = (
    1, 2, 5, 10, 20, 50, 100, 200, 500, 1_000, 2_000, 5_000, 10_000,
)

# How many recent sleep overshoots the adaptive spin stretch is computed from, how often it is
# recomputed (sorting the window every step would cost ~10 us at 1 kHz), and which quantile of
# the window it covers: the 2nd largest of 256 ignores a lone pre-emption spike (the spin would
# be pre-empted too, so chasing it only burns CPU) but follows a lasting change in wake latency,
# and, being above the 99th percentile, keeps the share of late steps under the 1 % that a
# step-lateness p99 looks at.
_ADAPT_WINDOW = 256
_ADAPT_EVERY = 16
_ADAPT_QUANTILE = 0.995
# Added to the observed overshoot quantile: wake latency has a tail beyond the window's
# quantile and the step after a wake also pays Python's own resumption cost.
_SPIN_MARGIN_NS = 60_000

_OVERRUN_POLICIES = ("skip", "stop", "catchup")
_TIMERS = ("auto", "timerfd", "call_at")

# Linux ABI values (linux/timerfd.h, sys/mman.h); TFD_* flags equal the O_* flags.
_TFD_TIMER_ABSTIME = 1
_MCL_CURRENT = 1
_MCL_FUTURE = 2
# timerfd_settime's system call number (asm/unistd.h) per machine; elsewhere libc's wrapper.
_SYS_TIMERFD_SETTIME = {"x86_64": 286, "aarch64": 86}


@dataclass(frozen=True)
class ClockConfig:
    """How a site's wall clock steps.

    dt_s: step period, s.
    spin_s: the longest stretch before each deadline spent busy-waiting instead of sleeping, s.
        The 2 ms default covers asyncio's millisecond timer granularity plus its extra-rounding
        case and ~0.3 ms wake latency, so even the ``call_at`` fallback is on time; with
        ``adaptive`` the clock starts at ``min(spin_s, dt_s / 2)`` and shrinks the stretch to
        what the observed sleep overshoot needs (a few hundred us with a timerfd).
    adaptive: follow the observed sleep overshoot (bounded by ``spin_s``); False spins ``spin_s``.
    timer: "timerfd" (Linux, hrtimer precision), "call_at" (asyncio's timer, portable) or "auto"
        (timerfd where available, else call_at).
    overrun: what to do when deadlines pass while a step runs: "skip" jumps to the current step
        and counts the missed ones; "stop" does the same but raises ClockOverrun once the run's
        total of missed steps exceeds ``max_missed``; "catchup" runs every overdue step at once,
        late (counted in ``late_steps``), so no step is lost: for sites whose plant is a
        model, where a late step harms nothing (a rig cannot go back in time: skip).
    max_missed: threshold of the "stop" policy, steps.
    fifo_priority: >0 asks apply_realtime_tuning for SCHED_FIFO at this priority (1-99).
    cpu_affinity: CPUs apply_realtime_tuning pins the calling thread to; empty leaves it alone.
    mlockall: apply_realtime_tuning locks current and future memory (no page faults mid-run).
    """

    dt_s: float = 0.01
    spin_s: float = 2e-3
    adaptive: bool = True
    timer: str = "auto"
    overrun: str = "skip"
    max_missed: int = 10
    fifo_priority: int = 0
    cpu_affinity: tuple[int, ...] = ()
    mlockall: bool = False

    def __post_init__(self) -> None:
        if not (self.dt_s > 0 and math.isfinite(self.dt_s)):
            raise ValueError(f"dt_s must be a positive number of seconds, got {self.dt_s!r}")
        if not (self.spin_s >= 0 and math.isfinite(self.spin_s)):
            raise ValueError(f"spin_s must be >= 0 s, got {self.spin_s!r}")
        if self.overrun not in _OVERRUN_POLICIES:
            raise ValueError(f"overrun must be one of {_OVERRUN_POLICIES}, got {self.overrun!r}")
        if self.timer not in _TIMERS:
            raise ValueError(f"timer must be one of {_TIMERS}, got {self.timer!r}")
        if self.max_missed < 0:
            raise ValueError(f"max_missed must be >= 0, got {self.max_missed!r}")


class ClockOverrun(IdhilError, RuntimeError):
    """More steps were missed than the "stop" overrun policy allows."""


@dataclass(frozen=True)
class ClockStats:
    """Lateness and cost of one run of a FixedStepClock.

    ``steps`` counts the steps that ran (were yielded); ``missed`` those skipped, which have no
    lateness and are not in the histogram nor the quantiles. ``spin_us`` is the spin stretch in
    use at the end. Lateness is the instant a step began (its tick was handed to the caller)
    minus its deadline; it is never negative. ``histogram[i]`` counts steps with lateness below
    ``bin_edges_us[i]`` and at or above the previous edge (0 for the first); the last entry
    counts the rest. ``cpu_fraction`` is the thread CPU time the clock itself used (its spin and
    bookkeeping, not the step bodies nor the tasks that ran while it slept) over the wall time
    of the run, 1.0 being one core.
    """

    dt_s: float
    timer: str
    steps: int
    missed: int
    late_steps: int
    bin_edges_us: tuple[int, ...]
    histogram: tuple[int, ...]
    p50_us: float
    p99_us: float
    max_us: float
    mean_us: float
    cpu_fraction: float
    spin_us: float

    def as_dict(self) -> dict[str, Any]:
        """The statistics as JSON-ready builtins."""
        d = asdict(self)
        d["bin_edges_us"] = list(self.bin_edges_us)
        d["histogram"] = list(self.histogram)
        return d


class _Timer(Protocol):
    name: str

    async def sleep_until(self, t_ns: int) -> None: ...

    def close(self) -> None: ...


class _CallAtTimer:
    """asyncio's own timer: portable, millisecond-grained under epoll."""

    name = "call_at"

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    async def sleep_until(self, t_ns: int) -> None:
        """Sleep until ``t_ns`` on the monotonic scale (the loop's clock), ns."""
        fut: asyncio.Future[None] = self._loop.create_future()
        # loop.time() is time.monotonic(), so the absolute instant carries over unchanged.
        handle = self._loop.call_at(t_ns / 1e9, _resolve, fut)
        try:
            await fut
        finally:
            handle.cancel()

    def close(self) -> None:
        pass


class _ITimerSpec(ctypes.Structure):
    # struct itimerspec { struct timespec it_interval, it_value; } with time_t and long fields.
    _fields_ = [
        ("interval_s", ctypes.c_long),
        ("interval_ns", ctypes.c_long),
        ("value_s", ctypes.c_long),
        ("value_ns", ctypes.c_long),
    ]


class _TimerFd:
    """A Linux timerfd on CLOCK_MONOTONIC watched by the event loop: hrtimer-precise wakes."""

    name = "timerfd"

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        """Raises OSError (or NotImplementedError from a loop without add_reader) if unusable."""
        if not sys.platform.startswith("linux"):
            raise OSError("timerfd is Linux-only")
        libc = ctypes.CDLL(None, use_errno=True)
        self._create = libc.timerfd_create
        self._create.argtypes = [ctypes.c_int, ctypes.c_int]
        self._settime = _timerfd_settime(libc)
        fd = self._create(time.CLOCK_MONOTONIC, os.O_NONBLOCK | os.O_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self._fd = fd
        self._loop = loop
        self._fut: asyncio.Future[None] | None = None
        self._spec = _ITimerSpec()
        try:
            loop.add_reader(fd, self._on_ready)
        except BaseException:
            os.close(fd)
            raise

    async def sleep_until(self, t_ns: int) -> None:
        """Sleep until ``t_ns`` on CLOCK_MONOTONIC (time.monotonic_ns), ns."""
        spec = self._spec
        spec.value_s, spec.value_ns = divmod(t_ns, 1_000_000_000)
        # Re-arming also clears any expiry left over from a cancelled sleep.
        if self._settime(self._fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")
        self._fut = self._loop.create_future()
        try:
            await self._fut
        finally:
            self._fut = None

    def _on_ready(self) -> None:
        try:
            os.read(self._fd, 8)
        except BlockingIOError:
            return
        if self._fut is not None and not self._fut.done():
            self._fut.set_result(None)

    def close(self) -> None:
        self._loop.remove_reader(self._fd)
        os.close(self._fd)


def _timerfd_settime(libc: ctypes.CDLL) -> Any:
    """timerfd_settime(fd, flags, new, old) that bypasses preloaded interposers (see the
    module docstring): the raw system call where its number is known, libc's otherwise."""
    number = _SYS_TIMERFD_SETTIME.get(platform.machine())
    if number is None:
        settime = libc.timerfd_settime
        settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_ITimerSpec),
                            ctypes.c_void_p]
        return settime
    syscall = libc.syscall
    syscall.restype = ctypes.c_long

    def settime(fd: int, flags: int, new: Any, old: Any) -> int:
        return syscall(ctypes.c_long(number), ctypes.c_int(fd), ctypes.c_int(flags), new,
                       ctypes.c_void_p(old))

    return settime


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


def _open_timer(kind: str, loop: asyncio.AbstractEventLoop) -> _Timer:
    if kind == "call_at":
        return _CallAtTimer(loop)
    try:
        return _TimerFd(loop)
    except (OSError, AttributeError, NotImplementedError):
        if kind == "timerfd":
            raise
        return _CallAtTimer(loop)


def _wall_minus_monotonic_ns() -> int:
    """time.time_ns() minus time.monotonic_ns() now, ns.

    Takes the tightest of a few bracketed reads so the error is the gap between two clock
    reads (~0.1 us) rather than whatever pre-emption hit a single pair.
    """
    best_gap, offset = None, 0
    for _ in range(5):
        m0 = time.monotonic_ns()
        w = time.time_ns()
        m1 = time.monotonic_ns()
        if best_gap is None or m1 - m0 < best_gap:
            best_gap, offset = m1 - m0, w - (m0 + m1) // 2
    return offset


def _wall_to_monotonic_ns(wall_ns: int) -> int:
    """Map a time.time_ns() instant onto time.monotonic_ns(), ns."""
    return wall_ns - _wall_minus_monotonic_ns()


class FixedStepClock:
    """Fixed-step ticks on the wall clock; one run per instance (see module docstring)."""

    def __init__(
        self, cfg: ClockConfig, start_wall_ns: int | None = None, steps: int | None = None,
    ) -> None:
        """cfg: the clock's configuration.

        start_wall_ns: the agreed instant step 0 begins, on the time.time_ns() scale, ns; it is
            mapped once, here, to the monotonic scale the clock runs on. None starts when
            ticks() is first iterated. A start in the past counts the steps already due as
            missed (overrun policy applies).
        steps: stop after step ``steps - 1``; None runs until the caller stops iterating.
        """
        if steps is not None and steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps!r}")
        self._cfg = cfg
        self._dt_ns = round(cfg.dt_s * 1e9)
        self._spin_max_ns = round(cfg.spin_s * 1e9)
        if cfg.adaptive:
            # Never spin more than half a step: a stretch that swallows the whole step leaves
            # no sleep to measure, so the clock could not learn that it may shrink again.
            self._spin_max_ns = min(self._spin_max_ns, self._dt_ns // 2)
        self._spin_ns = self._spin_max_ns
        self._start_mono_ns = (
            None if start_wall_ns is None else _wall_to_monotonic_ns(start_wall_ns)
        )
        self._steps = steps
        self._started = False
        self._timer_name = cfg.timer
        self._overshoots: deque[int] = deque(maxlen=_ADAPT_WINDOW)
        self._since_adapt = 0
        self._edges_ns = [e * 1000 for e in LATENESS_BIN_EDGES_US]
        self._hist = [0] * (len(LATENESS_BIN_EDGES_US) + 1)
        self._lateness_ns = array("q")
        self._missed = 0
        self._late_steps = 0  # catchup policy: steps begun a whole step or more late
        self._cpu_ns = 0
        self._run_start_ns = 0
        self._last_tick_ns = 0
        self._first_tick_ns = 0
        self._first_tick_wall_ns = 0
        self._t0_ns = 0

    @property
    def last_lateness_ns(self) -> int:
        """Lateness of the most recent step, ns (0 before the first)."""
        return self._lateness_ns[-1] if self._lateness_ns else 0

    @property
    def missed(self) -> int:
        """Steps skipped so far because their deadline passed while an earlier step ran."""
        return self._missed

    @property
    def late_steps(self) -> int:
        """Steps begun a whole step or more late so far (the catchup policy runs them)."""
        return self._late_steps

    @property
    def start_monotonic_ns(self) -> int:
        """Step 0's deadline on the time.monotonic_ns() scale, ns: the agreed start instant
        as mapped at construction (0 if none was given: the clock starts when iterated)."""
        return self._start_mono_ns or 0

    @property
    def first_tick_ns(self) -> int:
        """When step 0 (the first step that ran) began, time.monotonic_ns() scale, ns; 0
        before it."""
        return self._first_tick_ns

    @property
    def first_deadline_ns(self) -> int:
        """Step 0's deadline, time.monotonic_ns() scale, ns; 0 before the clock runs."""
        return self._t0_ns

    @property
    def first_tick_wall_ns(self) -> int:
        """The same instant on the wall clock (time.time_ns()), ns; 0 before it."""
        return self._first_tick_wall_ns

    @property
    def last_tick_ns(self) -> int:
        """When the most recent step began, on the time.monotonic_ns() scale, ns."""
        return self._last_tick_ns

    async def ticks(self) -> AsyncIterator[int]:
        """Yield the step index k = 0, 1, 2, ... as each step's deadline arrives.

        Missed steps are skipped (their indices are not yielded) and counted, or raise
        ClockOverrun under the "stop" policy. When breaking out early, close the iterator
        (contextlib.aclosing) so the timer is released promptly.
        """
        if self._started:
            raise RuntimeError("a FixedStepClock runs once; make a new one for another run")
        self._started = True
        cfg, dt = self._cfg, self._dt_ns
        mono, cpu = time.monotonic_ns, time.thread_time_ns
        timer = _open_timer(cfg.timer, asyncio.get_running_loop())
        self._timer_name = timer.name
        self._run_start_ns = mono()
        t0 = self._run_start_ns if self._start_mono_ns is None else self._start_mono_ns
        self._t0_ns = t0
        k = 0
        try:
            while self._steps is None or k < self._steps:
                cpu_a = cpu()
                deadline = t0 + k * dt
                wake = deadline - self._spin_ns
                now = mono()
                if wake > now:
                    self._cpu_ns += cpu() - cpu_a
                    await timer.sleep_until(wake)
                    cpu_a = cpu()
                    now = mono()
                    self._observe_overshoot(now - wake)
                while now < deadline:
                    now = mono()
                late = now - deadline
                if late >= dt:
                    if cfg.overrun == "catchup":
                        self._late_steps += 1
                        # An overdue step has no sleep before it, so the loop's other tasks
                        # (the network's receive, a device's exchange) would not run until
                        # the site has caught up: let them have one turn per step.
                        self._cpu_ns += cpu() - cpu_a
                        await asyncio.sleep(0)
                        cpu_a = cpu()
                    else:
                        k, late = self._skip(k, late)
                        if self._steps is not None and k >= self._steps:
                            break
                self._record(late)
                self._cpu_ns += cpu() - cpu_a
                self._last_tick_ns = now
                if not self._first_tick_ns:
                    # The wall clock at `now`, from bracketed reads: the stamp pairs the two
                    # clocks to well under a microsecond however long the step's bookkeeping
                    # took since `now` (the host bed reads each site's true clock offset and
                    # drift from it).
                    self._first_tick_ns = now
                    self._first_tick_wall_ns = now + _wall_minus_monotonic_ns()
                yield k
                k += 1
        finally:
            timer.close()

    def _skip(self, k: int, late: int) -> tuple[int, int]:
        """Jump from step k, ``late`` ns past its deadline, to the current step."""
        behind = late // self._dt_ns
        if self._steps is not None:
            behind = min(behind, self._steps - k)
        self._missed += behind
        if self._cfg.overrun == "stop" and self._missed > self._cfg.max_missed:
            raise ClockOverrun(
                f"{self._missed} steps missed (max {self._cfg.max_missed}) at step {k + behind}: "
                f"step {k} began {late / 1e6:.3f} ms after its deadline (dt "
                f"{self._dt_ns / 1e6:g} ms)"
            )
        return k + behind, late - behind * self._dt_ns

    def _record(self, late_ns: int) -> None:
        self._lateness_ns.append(late_ns)
        self._hist[bisect.bisect_right(self._edges_ns, late_ns)] += 1

    def _observe_overshoot(self, overshoot_ns: int) -> None:
        """Adapt the spin stretch to how late the sleeps wake (see module docstring)."""
        if not self._cfg.adaptive:
            return
        self._overshoots.append(max(0, overshoot_ns))
        self._since_adapt += 1
        if self._since_adapt < _ADAPT_EVERY:
            return
        self._since_adapt = 0
        window = sorted(self._overshoots)
        q = window[min(len(window) - 1, int(_ADAPT_QUANTILE * len(window)))]
        self._spin_ns = min(self._spin_max_ns, q + _SPIN_MARGIN_NS)

    def stats(self) -> ClockStats:
        """Statistics of the run so far (valid mid-run and after it)."""
        lat = sorted(self._lateness_ns)
        n = len(lat)

        def quantile_us(q: float) -> float:
            # Nearest rank: the smallest lateness that at least a fraction q of steps do not
            # exceed.
            return lat[max(0, math.ceil(q * n) - 1)] / 1e3 if n else 0.0

        wall = self._last_tick_ns - self._run_start_ns
        return ClockStats(
            dt_s=self._cfg.dt_s,
            timer=self._timer_name,
            steps=n,
            missed=self._missed,
            late_steps=self._late_steps,
            bin_edges_us=LATENESS_BIN_EDGES_US,
            histogram=tuple(self._hist),
            p50_us=quantile_us(0.50),
            p99_us=quantile_us(0.99),
            max_us=lat[-1] / 1e3 if n else 0.0,
            mean_us=sum(lat) / n / 1e3 if n else 0.0,
            cpu_fraction=self._cpu_ns / wall if wall > 0 else 0.0,
            spin_us=self._spin_ns / 1e3,
        )


def apply_realtime_tuning(cfg: ClockConfig) -> list[str]:
    """Apply the opt-in real-time settings of ``cfg`` to the calling thread and process.

    SCHED_FIFO and affinity apply to the calling thread (run it from the event loop's thread);
    mlockall to the whole process. Returns one warning per setting the machine refused (e.g.
    EPERM in a container without CAP_SYS_NICE / CAP_IPC_LOCK); never raises for that, so a site
    runs untuned rather than not at all. Callers log the warnings.
    """
    warnings: list[str] = []
    if cfg.fifo_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.fifo_priority))
        except (OSError, AttributeError, ValueError, OverflowError) as exc:
            warnings.append(f"SCHED_FIFO priority {cfg.fifo_priority} not applied: {exc}")
    if cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, cfg.cpu_affinity)
        except (OSError, AttributeError, ValueError, OverflowError) as exc:
            warnings.append(f"CPU affinity {list(cfg.cpu_affinity)} not applied: {exc}")
    if cfg.mlockall:
        problem = _mlockall()
        if problem:
            warnings.append(f"mlockall not applied: {problem}")
    return warnings


def _mlockall() -> str | None:
    """Lock current and future pages in RAM; the reason it failed, or None."""
    if not sys.platform.startswith("linux"):
        return "only supported on Linux"
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            return None
        err = ctypes.get_errno()
    except (OSError, AttributeError) as exc:
        return str(exc)
    return f"[Errno {err}] {os.strerror(err)}"
