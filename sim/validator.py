"""Closed-loop validation of training checkpoints, beside the training or in line with it.

Validation (sim.train.validate) rolls every checkpoint out on held-out configurations for
1000-1500 steps; over a curriculum that is about half of the training's work, and none of the
training depends on it: only the choice of the best checkpoint does. With a second core the
validations run in a child process while DAgger goes on with the next rounds; the results are
taken in the order the checkpoints were made, so the chosen checkpoint, the history and every
number in them are the same as validating in line (the training itself is untouched).

The trainer takes the finished results at each validation point and waits for all but the
newest: at most one validation runs while the training goes on, which bounds memory and keeps
a saved checkpoint's account of the run complete but for that one (a resumed run redoes it).
"""

from __future__ import annotations

import copy
import multiprocessing
import os
import time
import traceback
import warnings
from collections import deque

from agent.errors import ConfigError

# One checkpoint's validation takes 20-60 s on this project's configurations; one that has not
# come back after this long means the child is stuck [s].
VALIDATION_TIMEOUT_S = 3600.0
# How long close() waits for the child to leave after its pipe closes, then after SIGTERM [s].
STOP_S = 5.0


# A child takes a few seconds to start (spawn, torch, numba's cache); validations of fewer
# robot-steps than this (a second or two of rollouts) run in line.
MIN_BACKGROUND_ROBOT_STEPS = 1_000_000


def background_workers(cfg) -> int:
    """1 where this process may use a second core and cfg's validations are worth a child
    (validation beside the training), else 0 (in line)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    work = sum(v.trials * v.steps * v.n_robots for v in cfg.validation)
    return 1 if cores >= 2 and work >= MIN_BACKGROUND_ROBOT_STEPS else 0


def validate_state(cfg, state: dict) -> dict:
    """The metrics of a checkpoint: sim.train.validate on cfg's model loaded with state."""
    from agent import policy as policy_mod
    from sim import train

    model = train.build_model(cfg)
    model.load_state_dict(state)
    return train.validate(cfg, policy_mod.from_module(model, train.manifest_for(cfg, {})))


def _serve(conn) -> None:
    """The child: validates each (cfg, state) it receives until its pipe closes."""
    import signal

    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the trainer's, which stops this
    torch.set_num_threads(1)  # one core for the validations, the other stays the training's
    warnings.simplefilter("ignore")  # the training shows its own warnings
    while True:
        try:
            job = conn.recv()  # the parent's end closing (or the parent dying) ends the child
        except EOFError:
            return
        try:
            conn.send(("ok", validate_state(*job)))
        except Exception:  # reported to the parent, which raises it
            conn.send(("error", traceback.format_exc()))


class Validator:
    """Validates the checkpoints (episode, model state) of one training run: in line
    (`workers` 0) or in one child process (1). `done` returns (episode, state, metrics) of the
    finished validations in the order they were submitted."""

    def __init__(self, cfg, workers: int):
        self.cfg = cfg
        self.pending: deque[tuple[int, dict, dict | None]] = deque()
        self.child = self.conn = None
        if workers:
            ctx = multiprocessing.get_context("spawn")  # no fork of a process holding torch
            self.conn, child_end = ctx.Pipe()
            self.child = ctx.Process(target=_serve, args=(child_end,), daemon=True)
            self.child.start()
            child_end.close()

    def submit(self, episode: int, state: dict) -> None:
        state = copy.deepcopy(state)
        if self.child is None:
            self.pending.append((episode, state, validate_state(self.cfg, state)))
        else:
            self.conn.send((self.cfg, state))
            self.pending.append((episode, state, None))

    def done(self, keep_pending: int = 0) -> list[tuple[int, dict, dict]]:
        """The finished validations, after waiting for all but the newest `keep_pending`."""
        out = []
        while self.pending:
            episode, state, metrics = self.pending[0]
            if metrics is None:
                must_wait = len(self.pending) > keep_pending
                if not must_wait and not self.conn.poll():
                    break
                metrics = self._receive(episode)
            self.pending.popleft()
            out.append((episode, state, metrics))
        return out

    def unfinished(self) -> list[tuple[int, dict]]:
        """(episode, state) of the validations not yet taken: a resumed run submits them again."""
        return [(episode, state) for episode, state, _ in self.pending]

    def _receive(self, episode: int) -> dict:
        deadline = time.monotonic() + VALIDATION_TIMEOUT_S
        while not self.conn.poll(1.0):
            if not self.child.is_alive():
                raise ConfigError(
                    f"train: the validation process died (exit code {self.child.exitcode})"
                    f" while validating episode {episode}"
                )
            if time.monotonic() > deadline:
                raise ConfigError(
                    f"train: the validation of episode {episode} did not finish within"
                    f" {VALIDATION_TIMEOUT_S:g} s"
                )
        status, value = self.conn.recv()
        if status != "ok":
            raise RuntimeError(f"train: validating episode {episode} failed:\n{value}")
        return value

    def close(self) -> None:
        """Stops the child by its PID: its pipe closes; one still validating gets SIGTERM."""
        if self.child is None:
            return
        child, self.child = self.child, None
        self.conn.close()
        child.join(STOP_S if not self.pending else 0.1)
        if child.is_alive():
            child.terminate()
            child.join(STOP_S)
        if child.is_alive():
            child.kill()
            child.join(STOP_S)
