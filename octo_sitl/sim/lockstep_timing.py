"""Wall-clock timing of a swarm plant's lockstep steps (where a step's time goes).

Per step of `dt` s of sim time the swarm plant marks: the start, the end of sending every
vehicle's HIL_SENSOR, each vehicle's answer (HIL_ACTUATOR_CONTROLS parsed), the end of the
physics (with the contacts and the wake), the end of the bookkeeping (log rows, events) and
the end of the pacing sleep. Only flight steps (some vehicle armed) are counted: start-up holds
sim time on purpose. Running sums, maxima and 0.25 ms histograms (no per-step storage), so
an hour of flight costs no memory; `summary()` is one line, `as_dict()` the JSON figures.
Times are wall seconds from time.perf_counter.
"""

from __future__ import annotations

from dataclasses import dataclass, field

BIN_S = 0.00025  # histogram bin, s of wall
N_BINS = 200  # 0..50 ms; the last bin holds everything longer
PHASES = ("send", "wait", "physics", "finish", "work", "step")


def _bin(x: float) -> int:
    return min(N_BINS - 1, max(0, int(x / BIN_S)))


@dataclass
class _Stat:
    """Sum, maximum and histogram of one duration (s)."""

    n: int = 0
    total: float = 0.0
    worst: float = 0.0
    hist: list[int] = field(default_factory=lambda: [0] * N_BINS)

    def add(self, x: float) -> None:
        self.n += 1
        self.total += x
        if x > self.worst:
            self.worst = x
        self.hist[_bin(x)] += 1

    def mean(self) -> float:
        return self.total / self.n if self.n else float("nan")

    def quantile(self, q: float) -> float:
        """The upper edge of the bin holding the q-quantile (s; NaN when empty)."""
        if not self.n:
            return float("nan")
        need, seen = q * self.n, 0
        for k, c in enumerate(self.hist):
            seen += c
            if seen >= need:
                return (k + 1) * BIN_S
        return N_BINS * BIN_S

    def as_dict(self) -> dict:
        return {"mean_ms": self.mean() * 1e3, "p50_ms": self.quantile(0.5) * 1e3,
                "p90_ms": self.quantile(0.9) * 1e3, "p99_ms": self.quantile(0.99) * 1e3,
                "max_ms": self.worst * 1e3, "hist_0p25ms": self.hist}


@dataclass
class LockstepTiming:
    """Where the wall time of the flight's lockstep steps goes (one swarm session)."""

    dt: float  # s of sim time per step (the budget at real time)
    vehicles: int
    phases: dict[str, _Stat] = field(default_factory=dict)
    answers: list[_Stat] = field(default_factory=list)  # per vehicle: its send to its answer
    last_answer: list[int] = field(default_factory=list)  # times vehicle i answered last
    steps: int = 0  # every step, flight or not
    late: int = 0  # flight steps whose work took longer than dt
    late_s: float = 0.0  # wall s of work beyond dt, summed over the late steps
    _t: list[float] = field(default_factory=lambda: [0.0] * 5, repr=False)
    _sent: list[float] = field(default_factory=list, repr=False)
    _got: list[float] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self.phases = {p: _Stat() for p in PHASES}
        self.answers = [_Stat() for _ in range(self.vehicles)]
        self.last_answer = [0] * self.vehicles
        self._sent = [0.0] * self.vehicles
        self._got = [0.0] * self.vehicles

    # -- the marks of one step, in order (t: time.perf_counter())

    def start(self, t: float) -> None:
        self._t[0] = t

    def sent(self, i: int, t: float) -> None:
        """Vehicle i's HIL_SENSOR is written."""
        self._sent[i] = t
        self._got[i] = 0.0

    def all_sent(self, t: float) -> None:
        self._t[1] = t

    def answered(self, i: int, t: float) -> None:
        """Vehicle i's answer is parsed."""
        self._got[i] = t

    def all_answered(self, t: float) -> None:
        self._t[2] = t

    def stepped(self, t: float) -> None:
        """The physics, contacts and wake are done."""
        self._t[3] = t

    def finished(self, t: float) -> None:
        """Log rows and events are written."""
        self._t[4] = t

    def paced(self, t: float, flight: bool) -> None:
        """The pacing sleep is over: the step ends (counted when `flight`)."""
        self.steps += 1
        if not flight:
            return
        t0, t1, t2, t3, t4 = self._t
        ph = self.phases
        ph["send"].add(t1 - t0)
        ph["wait"].add(t2 - t1)
        ph["physics"].add(t3 - t2)
        ph["finish"].add(t4 - t3)
        ph["work"].add(t4 - t0)
        if t4 - t0 > self.dt:
            self.late += 1
            self.late_s += t4 - t0 - self.dt
        ph["step"].add(t - t0)
        last, worst = -1, -1.0
        for i in range(self.vehicles):
            if self._got[i] > 0.0:
                lat = self._got[i] - self._sent[i]
                self.answers[i].add(lat)
                if self._got[i] > worst:
                    last, worst = i, self._got[i]
        if last >= 0:
            self.last_answer[last] += 1

    # -- results

    def summary(self) -> str:
        """One line: the flight steps' work time against the budget and where it goes."""
        w = self.phases["work"]
        if not w.n:
            return f"lockstep timing: no flight steps ({self.steps} steps in all)"
        ms = 1e3
        parts = ", ".join(f"{p} {self.phases[p].mean() * ms:.2f}"
                          for p in ("send", "wait", "physics", "finish"))
        ans = " ".join(f"{a.mean() * ms:.2f}/{a.quantile(0.99) * ms:.1f}" for a in self.answers)
        return (f"lockstep timing of {w.n} flight steps ({self.dt * ms:g} ms of sim each): "
                f"work per step mean {w.mean() * ms:.2f} ms, p50 {w.quantile(0.5) * ms:.2f}, "
                f"p90 {w.quantile(0.9) * ms:.2f}, p99 {w.quantile(0.99) * ms:.2f}, max "
                f"{w.worst * ms:.1f}; over the {self.dt * ms:g} ms budget {self.late} "
                f"({100 * self.late / w.n:.1f}%, by {self.late_s / max(1, self.late) * ms:.2f} "
                f"ms on average); mean ms {parts}; "
                f"answer latency per vehicle mean/p99 ms {ans}; last to answer "
                f"{self.last_answer}")

    def as_dict(self) -> dict:
        w = self.phases["work"]
        return {"dt_s": self.dt, "vehicles": self.vehicles, "steps": self.steps,
                "flight_steps": w.n, "bin_s": BIN_S,
                "late": self.late, "late_s": self.late_s,
                "phases": {p: s.as_dict() for p, s in self.phases.items()},
                "answer_latency": [a.as_dict() for a in self.answers],
                "last_to_answer": self.last_answer}
