"""The asynchronous hierarchical executor (AHE, paper §3.4): the parser, the scene module and the action module,
each at its own rate, each reading the newest output of the module above it and never waiting for it.

    parser (v1)   snapshot -> primitive text                      buffer: the newest primitive
    scene  (v2)   snapshot + newest primitive -> F_M'             buffer: the newest waypoint feature
    action (v3)   snapshot + newest primitive + newest F_M' -> A  every control step

A *snapshot* is what the control loop saw at one step: the encoded frame history, the state, the instruction (and
the parser's observation). The control loop makes one every step (the image encoder runs there: new image ->
action is the control step we time), and each module reads the newest one when it starts. Buffers hold one item,
the newest: a module still busy leaves its previous output in place, as the paper says.

Decisions the paper leaves open (docs/design.md §11):
- rates are given in Hz and kept in the paper's proportions (3 : 10 : 30) at this env's 10 Hz control rate:
  1, 3.33 and 10 Hz (`Rates()`); `Rates.paper()` is the paper's 3, 10, 30 Hz for a 30 Hz env;
- the first output of the parser and of the scene module is awaited at the start of an episode (the robot does not
  move before it has a plan); after that nothing waits;
- `sync` runs every module at every step (what `pivot_r.evaluation.runner` does without an executor).

Two clocks behind one interface (`step(obs, info) -> action`):
- `SimulatedExecutor`: a deterministic clock. Control step k happens at k / v3 seconds. A module due at a tick
  starts there if it is free, computes on that tick's snapshot at once, and its output becomes visible `latency`
  seconds later: the one charged in `latency_ms` (say SmolLM2's 19 s while the fast `grounded` parser computes the
  answer), else FAST_LATENCY_MS, ready by the next control tick, as every module of the `cpu` preset is on these
  CPUs (bench_ahe.json: scene module p95 11 ms, `perceived` parser p95 24 ms, against a 100 ms tick). The latency
  measured on each call is recorded but never moves the timeline, so a loaded machine plays the same run: success
  under staleness is reproducible from a seed.
- `ThreadedExecutor`: real threads on the wall clock, for timing and for the live viewer.

Faults never stop the control loop: a module that raises or returns garbage (NaN, the wrong shape or type) keeps
its last good output, and the fault is counted; a module whose newest output is older than its deadline is
counted as stalled. `stop()` joins every thread, and says so if one does not end.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

MODULES = ("parser", "scene", "action")
FAULTS = ("raised", "garbage", "stalled")


@dataclass(frozen=True)
class Rates:
    """Module rates in Hz, v1 <= v2 <= v3; the action module runs at the env's control rate."""
    parser: float = 1.0
    scene: float = 10.0 / 3.0
    action: float = 10.0

    def __post_init__(self):
        values = (self.parser, self.scene, self.action)
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"rates must be finite numbers > 0 Hz, not {values}")
        if not self.parser <= self.scene <= self.action:
            raise ValueError(f"rates must rise down the hierarchy (parser <= scene <= action), not {values}")

    @classmethod
    def paper(cls) -> "Rates":
        return cls(3.0, 10.0, 30.0)

    def as_dict(self) -> dict[str, float]:
        return {"parser": self.parser, "scene": self.scene, "action": self.action}


class Pacer:
    """Keeps a loop at `rate_hz` on the wall clock: `wait()` sleeps out what is left of the period. A step that ran
    late starts the next period at once instead of trying to catch up."""

    def __init__(self, rate_hz: float, sleep: Callable[[float], Any] = time.sleep):
        self.period, self.sleep = 1.0 / rate_hz, sleep
        self.restart()

    def restart(self) -> None:
        self.tick = time.perf_counter()

    def wait(self) -> None:
        self.tick = max(self.tick + self.period, time.perf_counter() - self.period)
        self.sleep(max(0.0, self.tick - time.perf_counter()))


class Modules(Protocol):
    """The three modules and the control loop's own work, as the executor calls them."""
    def observe(self, obs: dict, info: dict) -> Any: ...                   # encoder + history -> snapshot
    def parse(self, snapshot) -> str: ...                                  # -> primitive text
    def predict_waypoint(self, snapshot, primitive: str): ...              # -> F_M' (None: no scene module)
    def act(self, snapshot, primitive: str, waypoint) -> np.ndarray: ...   # -> action (7,)


@dataclass
class Output:
    value: Any
    ready_at: float      # clock time (s) from which readers see it
    seen_at: float       # clock time (s) of the snapshot it was computed from


@dataclass
class ModuleStats:
    latency_ms: list[float] = field(default_factory=list)    # per call, wall clock
    started_at: list[float] = field(default_factory=list)    # clock time (s) of each call
    staleness_s: list[float] = field(default_factory=list)   # age of the output at each use by the action module
    faults: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FAULTS, 0))
    first_fault: str | None = None

    def fault(self, kind: str, what: str) -> None:
        self.faults[kind] += 1
        self.first_fault = self.first_fault or f"{kind}: {what}"

    def summary(self, elapsed_s: float) -> dict:
        lat = np.asarray(self.latency_ms, float)
        age = np.asarray(self.staleness_s, float)
        return {"calls": len(lat), "rate_hz": round(len(lat) / elapsed_s, 3) if elapsed_s > 0 else None,
                "latency_ms_p50": _pct(lat, 50), "latency_ms_p95": _pct(lat, 95),
                "staleness_s_mean": round(float(age.mean()), 4) if age.size else None,
                "staleness_s_p95": _pct(age, 95, 4), "faults": dict(self.faults), "first_fault": self.first_fault}


def _pct(a: np.ndarray, q: float, digits: int = 3):
    return round(float(np.percentile(a, q)), digits) if a.size else None


def check_output(module: str, value, expect: dict) -> str | None:
    """Why `value` is garbage for `module`, or None if it is usable. `expect` holds the action's and the waypoint
    feature's shapes (a model without a scene module predicts None)."""
    if module == "parser":
        return None if isinstance(value, str) and value else f"not a primitive text: {type(value).__name__}"
    if module == "scene" and value is None and expect.get("scene") is None:
        return None
    shape = tuple(getattr(value, "shape", ()) or ())
    if shape != tuple(expect[module]):
        return f"shape {shape}, expected {tuple(expect[module])}"
    array = value.detach().float().cpu().numpy() if hasattr(value, "detach") else np.asarray(value, float)
    return None if np.isfinite(array).all() else "not finite"


class _Executor:
    """What both clocks share: the modules, the buffers, the statistics and the fault handling."""

    def __init__(self, modules: Modules, mode: str = "ahe", rates: Rates = Rates(), expect: dict | None = None,
                 deadline_s: dict[str, float] | None = None):
        if mode not in ("ahe", "sync"):
            raise ValueError(f"mode must be 'ahe' or 'sync', not {mode!r}")
        self.modules, self.mode, self.rates = modules, mode, rates
        self.expect = dict(expect or {"action": (7,), "scene": None})
        # a module is stalled when its newest output is older than 3 of its periods (or the deadline given)
        self.deadline_s = {m: 3.0 / getattr(rates, m) for m in ("parser", "scene")} | dict(deadline_s or {})
        self.reset_stats()

    def reset_stats(self) -> None:
        self.stats = {m: ModuleStats() for m in MODULES}
        self.step_ms: list[float] = []     # the control step: snapshot (encoder) + action module (+ all, in sync)
        self.elapsed_s = 0.0
        self.timeline: list[tuple[str, float, float]] = []   # (module, start, end) in clock seconds
        # per control step: (its time, the time of the snapshot behind the primitive and behind F_M' it used)
        self.uses: list[tuple[float, float | None, float | None]] = []
        self._stalled: dict[str, bool] = {"parser": False, "scene": False}
        self._last_action: np.ndarray | None = None

    def _call(self, module: str, fn: Callable, *args, now: float):
        """Run one module call; (value, wall seconds) or (None, seconds) after a fault (counted)."""
        t0 = time.perf_counter()
        try:
            value = fn(*args)
        except Exception as e:
            seconds = time.perf_counter() - t0
            self.stats[module].fault("raised", f"{type(e).__name__}: {e}")
            return None, seconds
        seconds = time.perf_counter() - t0
        problem = check_output(module, value, self.expect)
        self.stats[module].latency_ms.append(1000.0 * seconds)
        self.stats[module].started_at.append(now)
        if problem:
            self.stats[module].fault("garbage", problem)
            return None, seconds
        return value, seconds

    def _use(self, module: str, out: Output | None, now: float) -> Any:
        """The value the action module reads from `module`'s buffer now, counting its age and any stall."""
        if out is None:
            return None
        age = now - out.seen_at
        self.stats[module].staleness_s.append(age)
        stalled = now - out.ready_at > self.deadline_s[module] and self.mode == "ahe"
        if stalled and not self._stalled[module]:
            self.stats[module].fault("stalled", f"newest output {now - out.ready_at:.2f} s old")
        self._stalled[module] = stalled
        return out.value

    def _read(self, buffers: dict, now: float) -> tuple:
        """The newest primitive and F_M' for the action module at `now`, with their ages recorded."""
        p, w = buffers["parser"], buffers["scene"]
        self.uses.append((now, p.seen_at if p else None, w.seen_at if w else None))
        return self._use("parser", p, now), self._use("scene", w, now)

    def _action(self, snapshot, primitive, waypoint, now: float) -> np.ndarray:
        if primitive is None or (waypoint is None and self.expect.get("scene") is not None):
            action = None  # nothing usable has ever come from above: hold still
        else:
            action, _ = self._call("action", self.modules.act, snapshot, primitive, waypoint, now=now)
        if action is not None:
            self._last_action = np.asarray(action, np.float32)
        return self._last_action if self._last_action is not None else np.zeros(self.expect["action"], np.float32)

    def report(self) -> dict:
        step = np.asarray(self.step_ms, float)
        return {"mode": self.mode, "rates_hz": self.rates.as_dict(), "steps": len(step),
                "control_step_ms_p50": _pct(step, 50), "control_step_ms_p95": _pct(step, 95),
                "control_step_ms_mean": round(float(step.mean()), 3) if step.size else None,
                "modules": {m: s.summary(self.elapsed_s) for m, s in self.stats.items()}}


FAST_LATENCY_MS = 1.0   # what the simulated clock charges a module it is not told about: ready by the next tick


class SimulatedExecutor(_Executor):
    """The deterministic clock: control step k at k / rates.action seconds; module outputs appear after their
    charged latency (FAST_LATENCY_MS unless `latency_ms` says otherwise)."""

    def __init__(self, modules: Modules, mode: str = "ahe", rates: Rates = Rates(),
                 latency_ms: dict[str, float] | None = None, **kw):
        super().__init__(modules, mode, rates, **kw)
        unknown = set(latency_ms or {}) - {"parser", "scene"}
        if unknown:
            raise ValueError(f"latency_ms charges the parser and the scene module, not {sorted(unknown)}")
        if any(not (math.isfinite(v) and v >= 0) for v in (latency_ms or {}).values()):
            raise ValueError(f"charged latencies must be finite and >= 0 ms, not {latency_ms}")
        self.latency_ms = {"parser": FAST_LATENCY_MS, "scene": FAST_LATENCY_MS, **(latency_ms or {})}
        self.reset()

    def reset(self) -> None:
        self.k = 0
        self.buffers: dict[str, Output | None] = {"parser": None, "scene": None}
        self.pending: dict[str, Output | None] = {"parser": None, "scene": None}
        self.next_tick = {"parser": 0.0, "scene": 0.0}

    def _run(self, module: str, now: float, *args) -> None:
        fn = self.modules.parse if module == "parser" else self.modules.predict_waypoint
        value, _ = self._call(module, fn, *args, now=now)  # its measured latency goes to the stats only
        charged = self.latency_ms[module] / 1000.0
        self.timeline.append((module, now, now + charged))
        if value is None:
            return
        first = self.buffers[module] is None and self.pending[module] is None
        out = Output(value, now if (first or self.mode == "sync") else now + charged, now)
        if out.ready_at <= now:
            self.buffers[module] = out
        else:
            self.pending[module] = out

    def step(self, obs: dict, info: dict) -> np.ndarray:
        now = self.k / self.rates.action
        t0 = time.perf_counter()
        snapshot = self.modules.observe(obs, info)
        for m in ("parser", "scene"):  # what has finished by now becomes visible
            if self.pending[m] is not None and self.pending[m].ready_at <= now:
                self.buffers[m], self.pending[m] = self.pending[m], None
        for m, period in (("parser", 1.0 / self.rates.parser), ("scene", 1.0 / self.rates.scene)):
            due = self.mode == "sync" or now + 1e-9 >= self.next_tick[m]
            busy = self.pending[m] is not None
            if due and not busy:
                if m == "parser":
                    self._run(m, now, snapshot)
                else:
                    primitive = self.buffers["parser"].value if self.buffers["parser"] else None
                    if primitive is not None:
                        self._run(m, now, snapshot, primitive)
                while self.next_tick[m] <= now + 1e-9:
                    self.next_tick[m] += period
        primitive, waypoint = self._read(self.buffers, now)
        action = self._action(snapshot, primitive, waypoint, now)
        self.timeline.append(("action", now, now))
        self.step_ms.append(1000.0 * (time.perf_counter() - t0))
        self.k += 1
        self.elapsed_s = self.k / self.rates.action
        return action

    def stop(self) -> None:
        """Nothing runs between steps on the simulated clock."""


class ThreadedExecutor(_Executor):
    """Real threads on the wall clock: the parser and the scene module each loop at their rate in a thread of
    their own; `step` (the caller's control loop) runs the encoder and the action module on their newest outputs."""

    def __init__(self, modules: Modules, mode: str = "ahe", rates: Rates = Rates(), first_output_timeout_s=120.0,
                 **kw):
        super().__init__(modules, mode, rates, **kw)
        self.first_output_timeout_s = first_output_timeout_s
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._clear()

    def _clear(self) -> None:
        self.buffers: dict[str, Output | None] = {"parser": None, "scene": None}
        self._snapshot: tuple[Any, float] | None = None
        self.t0 = time.perf_counter()

    def _now(self) -> float:
        return time.perf_counter() - self.t0

    def start(self) -> None:
        """Start the module threads (AHE only; sync runs everything in `step`)."""
        self.stop()
        self._stop = threading.Event()
        self._clear()
        if self.mode == "ahe":
            self._threads = [threading.Thread(target=self._loop, args=(m,), name=f"ahe-{m}", daemon=True)
                             for m in ("parser", "scene")]
            for t in self._threads:
                t.start()

    def _loop(self, module: str) -> None:
        pacer = Pacer(getattr(self.rates, module), sleep=self._stop.wait)  # stop() ends a wait at once
        while not self._stop.is_set():
            with self._lock:
                snap, primitive = self._snapshot, self.buffers["parser"]
            if snap is None or (module == "scene" and primitive is None):  # nothing to work on yet: look again soon
                self._stop.wait(0.002)
                pacer.restart()
                continue
            self._compute(module, snap, primitive)
            pacer.wait()

    def _compute(self, module: str, snap: tuple, primitive: Output | None) -> None:
        snapshot, seen_at = snap
        now = self._now()
        if module == "parser":
            value, seconds = self._call(module, self.modules.parse, snapshot, now=now)
        else:
            value, seconds = self._call(module, self.modules.predict_waypoint, snapshot, primitive.value, now=now)
        done = self._now()
        with self._lock:
            self.timeline.append((module, now, done))
            if value is not None:
                self.buffers[module] = Output(value, done, seen_at)

    def _await_first_outputs(self) -> None:
        deadline = time.perf_counter() + self.first_output_timeout_s
        while time.perf_counter() < deadline:
            with self._lock:
                if self.buffers["parser"] is not None and (self.buffers["scene"] is not None
                                                           or self.expect.get("scene") is None):
                    return
            if not any(t.is_alive() for t in self._threads):
                return
            time.sleep(0.005)

    def step(self, obs: dict, info: dict) -> np.ndarray:
        if not self._threads and self.mode == "ahe":
            self.start()
        t0 = time.perf_counter()
        now = self._now()
        snapshot = self.modules.observe(obs, info)
        if self.mode == "sync":
            value, _ = self._call("parser", self.modules.parse, snapshot, now=now)
            if value is not None:
                self.buffers["parser"] = Output(value, now, now)
            if self.buffers["parser"] is not None:
                value, _ = self._call("scene", self.modules.predict_waypoint, snapshot,
                                      self.buffers["parser"].value, now=now)
                if value is not None:
                    self.buffers["scene"] = Output(value, now, now)
            buffers = dict(self.buffers)
        else:
            with self._lock:
                first = self._snapshot is None
                self._snapshot = (snapshot, now)
            if first:  # the awaited first outputs are the episode's start-up, not a control step's cost
                waited = time.perf_counter()
                self._await_first_outputs()
                t0 += time.perf_counter() - waited
            with self._lock:
                buffers = dict(self.buffers)
        now = self._now()
        primitive, waypoint = self._read(buffers, now)
        action = self._action(snapshot, primitive, waypoint, now)
        with self._lock:
            self.timeline.append(("action", now, self._now()))
        self.step_ms.append(1000.0 * (time.perf_counter() - t0))
        self.elapsed_s = self._now()
        return action

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop and join the module threads; RuntimeError naming any that does not end within `timeout_s`."""
        self._stop.set()
        deadline = time.perf_counter() + timeout_s
        for t in self._threads:
            t.join(max(0.0, deadline - time.perf_counter()))
        alive = [t.name for t in self._threads if t.is_alive()]
        self._threads = []
        if alive:
            raise RuntimeError(f"AHE: {', '.join(alive)} did not stop within {timeout_s:g} s (a module call hangs)")

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
