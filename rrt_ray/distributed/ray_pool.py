"""Collection on Ray explorer actors: the CollectionPool interface (collect.py), asynchronous, with restarts.

`RayPool` is what `pool.make_pool` returns when explorer.num_actors > 0:
    grow(n) -> Transitions        n split exactly over the live actors, each share one call
    set_weights(version, weights) one ray.put, the same ObjectRef to every actor
    call / restore / stats / close
    submit(i, n) / collect() / drain() / pending()   requests in flight while the learner trains (arms/online.py)
A dead actor is restarted by Ray (explorer.max_restarts); the driver then re-seeds it
deterministically, re-syncs it to the current weights, and re-requests the chunk it lost, so
every transition that reaches the learner arrives exactly once.
"""

from __future__ import annotations

import functools
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import ray
from ray.exceptions import ActorDiedError, RayActorError

from rrt_ray.distributed.collect import CollectionPool, split, worker_factory
from rrt_ray.distributed.ray_start import start_ray
from rrt_ray.explorer.actor import ExplorerActor, NotBuilt
from rrt_ray.types import Transitions


def _wait_placed(refs: list, cpus: float, after_s: float = 5.0) -> None:
    """Actors Ray cannot place yet (a cluster short of CPUs) wait silently: say what they wait for, once."""
    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=after_s)
    if len(ready) < len(refs):
        free, total = ray.available_resources().get("CPU", 0.0), ray.cluster_resources().get("CPU", 0.0)
        print(f"[rrt-ray] waiting for Ray to start {len(refs) - len(ready)} of {len(refs)} explorer actor(s), "
              f"each needs {{'CPU': {cpus:g}}} (explorer.cpus_per_actor); the cluster has {free:g} of {total:g} "
              f"CPUs free", file=sys.stderr, flush=True)


def restart_seed(seed: np.random.SeedSequence, restarts: int) -> np.random.SeedSequence:
    """The seed of an actor's life number `restarts` (0 = its first): deterministic and distinct."""
    if restarts == 0:
        return seed
    # a child key far above any the collector might spawn itself, so lives never share a stream
    return np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, 1_000_000 + restarts))


@dataclass
class _Slot:
    handle: object
    seed: np.random.SeedSequence
    restarts: int = 0
    alive: bool = True
    build_ref: object = None  # the last `build` call
    recovering: bool = False  # a death was seen; until its re-build succeeds, further failures are that death
    retired: list[dict] = field(default_factory=list)  # last stats of earlier lives


class RayPool(CollectionPool):
    def __init__(self, kind: str, cfg, seeds: list[np.random.SeedSequence], weights=None, version: int = 0,
                 goal_on_termination: bool = True, on_restart: Callable[[dict], None] | None = None):
        """on_restart(event): told of each actor restart as it happens ({kind, actor, life, time})."""
        start_ray()
        self.kind, self.cfg, self.goal, self.on_restart = kind, cfg, goal_on_termination, on_restart
        self.version = int(version)
        self.weights_ref = ray.put(weights) if weights is not None else None
        e = cfg.explorer
        options = dict(num_cpus=e.cpus_per_actor, max_restarts=e.max_restarts)
        if ray.util.get_current_placement_group() is None:  # inside a Tune trial: stay in its bundles
            options["scheduling_strategy"] = "SPREAD"  # on a cluster: one actor per node first
        self.slots = [_Slot(ExplorerActor.options(**options).remote(), s) for s in seeds]
        for slot in self.slots:
            slot.build_ref = slot.handle.build.remote(self._recipe(slot.seed, 0), self.version, self.weights_ref)
        _wait_placed([slot.build_ref for slot in self.slots], options["num_cpus"])
        ray.get([slot.build_ref for slot in self.slots])  # a bad config fails here, with its own error
        self._flight: dict[object, tuple[int, int, float | None, int]] = {}  # ref -> (slot, n, epsilon, order)
        self._order = 0
        self._last_stats: dict[int, dict] = {}

    def _recipe(self, seed, restarts: int):
        return functools.partial(_build, self.kind, self.cfg, restart_seed(seed, restarts), self.goal)

    # -- async API -------------------------------------------------------------------------------
    @property
    def live(self) -> list[int]:
        return [i for i, s in enumerate(self.slots) if s.alive]

    def submit(self, i: int, n: int, epsilon: float | None = None) -> None:
        ref = self.slots[i].handle.grow.remote(n, epsilon)
        self._flight[ref] = (i, n, epsilon, self._order)
        self._order += 1

    def pending(self, i: int | None = None) -> int:
        """Transitions requested and not yet returned (by slot i, or by all)."""
        return sum(n for j, n, _, _ in self._flight.values() if i is None or j == i)

    def collect(self, timeout: float | None = None) -> list[tuple[int, Transitions]]:
        """(slot, transitions) of every grow that has finished, waiting up to `timeout` for the first."""
        if not self._flight:
            return []
        done, _ = ray.wait(list(self._flight), num_returns=1, timeout=timeout)
        if done:  # take everything else that is already there too
            done, _ = ray.wait(list(self._flight), num_returns=len(self._flight), timeout=0)
        out = []
        for ref in sorted(done, key=lambda r: self._flight[r][3]):
            i, n, eps, _ = self._flight.pop(ref)
            try:
                t, stats = ray.get(ref)
            except (RayActorError, NotBuilt) as err:  # NotBuilt: it died while idle and Ray restarted it
                self._on_death(i, n, eps, err)
                continue
            self._last_stats[i] = stats
            self.slots[i].recovering = False
            out.append((i, t))
        return out

    def _on_death(self, i: int, n: int, eps, err: Exception) -> None:
        if self._recover(i, err):
            self.submit(i, n, eps)  # the lost chunk, from the new life
        else:
            self._reassign(n, eps)

    def _recover(self, i: int, err: Exception) -> bool:
        """After a failed call to slot i: re-seed and re-sync its new life (True), or retire it (False)."""
        slot, limit = self.slots[i], self.cfg.explorer.max_restarts
        same = slot.recovering and not _succeeded(slot.build_ref)
        if isinstance(err, ActorDiedError) or (not same and slot.restarts >= limit):
            if slot.alive:
                slot.alive = False
                print(f"[rrt-ray] explorer {i} ({self.kind}) is dead for good after {slot.restarts} restarts "
                      f"(explorer.max_restarts={limit}); {len(self.live)} left", file=sys.stderr, flush=True)
            return False
        if same:
            time.sleep(0.05)  # still restarting: do not spin on calls that fail at once
        else:  # a new death: count it, log it, re-seed the next life
            slot.restarts += 1
            if i in self._last_stats:
                slot.retired.append(self._last_stats.pop(i))
            if self.on_restart is not None:
                self.on_restart({"kind": self.kind, "actor": i, "life": slot.restarts, "time": time.time()})
            print(f"[rrt-ray] explorer {i} ({self.kind}) died ({type(err).__name__}); Ray is restarting it "
                  f"({slot.restarts}/{limit}). It is re-seeded and re-synced to weights v{self.version}; "
                  f"transitions it had not delivered are grown again, none already merged is lost",
                  file=sys.stderr, flush=True)
        slot.recovering = True
        slot.build_ref = slot.handle.build.remote(self._recipe(slot.seed, slot.restarts), self.version,
                                                  self.weights_ref)
        return True

    def _reassign(self, n: int, eps) -> None:
        live = self.live
        if not live:
            raise RuntimeError(f"every {self.kind} explorer actor is dead (explorer.max_restarts="
                               f"{self.cfg.explorer.max_restarts} restarts each were used up)")
        for j, k in zip(live, split(n, len(live))):
            if k:
                self.submit(j, k, eps)

    # -- the InlinePool interface ----------------------------------------------------------------
    def grow(self, n: int, epsilon: float | None = None) -> Transitions:
        """n transitions, split exactly over the live actors, returned in actor order."""
        for i, k in zip(self.live, split(n, len(self.live))):
            if k:
                self.submit(i, k, epsilon)
        parts: list[tuple[int, int, Transitions]] = []
        seq = 0
        while self._flight:
            for i, t in self.collect():
                parts.append((i, seq, t))
                seq += 1
        parts.sort(key=lambda p: (p[0], p[1]))  # actor order: the same seeds give the same buffer
        return Transitions.concatenate([t for _, _, t in parts])

    def set_weights(self, version: int, weights) -> None:
        self.version = int(version)
        self.weights_ref = ray.put(weights)  # once; every actor gets the same ref
        for i in self.live:
            self.slots[i].handle.set_weights.remote(self.version, self.weights_ref)

    def call(self, method: str, *args) -> list:
        return [r for _, r in self._gather([(i, method, args) for i in self.live])]

    def drain(self) -> list[tuple[int, Transitions]]:
        out = []
        while self._flight:
            out += self.collect()
        return out

    def restore(self, states: list[dict], restarts: list[int] = ()) -> None:
        """Each live actor back to its checkpointed state (one that dies meanwhile is rebuilt, then restored).
        Its stats are noted at once: a life that dies before its next grow returns still counts its forest.
        `restarts`: each actor's count at the checkpoint, so a later restart continues its seed sequence."""
        before = [s.restarts for s in self.slots]
        calls = [(i, "restore", (s,)) for i, s in zip(self.live, states)]
        for i, stats in self._gather(calls, on_shell=True):
            self._last_stats[i] = stats
        for slot, k, b in zip(self.slots, restarts, before):
            slot.restarts = int(k) + slot.restarts - b  # deaths during the restore still count

    def _gather(self, calls: list[tuple[int, str, tuple]], on_shell: bool = False) -> list[tuple[int, object]]:
        """(slot, result) of the calls, in order; one that meets a restarted actor is retried on its new life,
        one whose actor is dead for good is left out. `on_shell`: a method of the actor, not its collector."""
        def send(i, method, args):
            handle = self.slots[i].handle
            return getattr(handle, method).remote(*args) if on_shell else handle.call.remote(method, *args)

        refs = [send(*c) for c in calls]  # all at once
        out = []
        for (i, method, args), ref in zip(calls, refs):
            while True:
                try:
                    out.append((i, ray.get(ref)))
                    break
                except (RayActorError, NotBuilt) as err:
                    if not self._recover(i, err):
                        break
                    ref = send(i, method, args)
        return out

    def stats(self) -> list[dict]:
        """Each live actor's stats plus the last stats of every earlier life (so counts add up)."""
        live = self.call("stats")
        dead = [self._last_stats[i] for i, s in enumerate(self.slots) if not s.alive and i in self._last_stats]
        return live + dead + [r for s in self.slots for r in s.retired]

    @property
    def restarts(self) -> int:
        return sum(s.restarts for s in self.slots)

    @property
    def restart_counts(self) -> list[int]:
        return [s.restarts for s in self.slots]

    def where(self) -> list[dict]:
        return ray.get([self.slots[i].handle.where.remote() for i in self.live])

    def close(self) -> None:
        for s in self.slots:
            ray.kill(s.handle, no_restart=True)
        self.slots, self._flight = [], {}


def _build(kind, cfg, seed, goal, version, weights):
    # module-level, so a recipe pickles by reference and the weights travel apart as one ObjectRef
    return worker_factory(kind, cfg, seed, weights=weights, version=version, goal_on_termination=goal)()


def _succeeded(ref) -> bool:
    done, _ = ray.wait([ref], timeout=0)
    if not done:
        return False
    try:
        ray.get(ref)
        return True
    except RayActorError:
        return False
