"""The `Planner`: WCD over any backbone (the package's docstring shows its use)."""

from __future__ import annotations

import time
from concurrent.futures import Future
from typing import Any

import numpy as np
import torch
from torch import Tensor

from wcd.base.seeds import derive_seed
from wcd.online.audit import FusionWeight, frame_errors
from wcd.online.labels import step_labels
from wcd.online.state import TaskState
from wcd.online.store import TaskStateStore, config_changes
from wcd.online.updater import PredictorUpdater, Trained
from wcd.planner.config import PlannerConfig, progress_head_for, selector_needs, verifier_for
from wcd.planner.decision import Decision, HindsightFn, PendingDecision, PlannerPosition
from wcd.planner.scoring import computable, compute_context_scores, compute_privileged_scores
from wcd.record import StepRecord
from wcd.scores.demo_progress import ProgressHead
from wcd.scores.features import Features, candidate_features, feature_dims
from wcd.scores.proposal import sample_candidates
from wcd.scores.registry import LOOKAHEAD_SCORES, SCORES, DecisionContext, reads_head
from wcd.select import (
    PRIVILEGED_SCORES,
    Choice,
    Score,
    StepScores,
    finite_choice,
    make_selector,
)
from wcd.wam.protocol import Candidates, Observation, WorldActionModel, encode_observation


def _list(x: Tensor | None) -> list[float] | None:
    return None if x is None else [float(v) for v in x.detach().to(torch.float64).flatten()]


class Planner:
    """WCD over any `WorldActionModel`.

    Args:
        model: the frozen backbone.
        config: planner settings.
        store: where per-task online state lives; shared between planners to share what they
            learn about a task. Default: a private in-memory store.
        progress_head: the demonstration-progress head (default: the one saved at
            `config.progress_head`, if any); checked against the backbone.
    """

    def __init__(
        self,
        model: WorldActionModel,
        config: PlannerConfig | None = None,
        store: TaskStateStore | None = None,
        progress_head: ProgressHead | None = None,
    ) -> None:
        self.model = model
        self.config = config or PlannerConfig()
        self.selector = make_selector(self.config.selector, self.config.progress_weight)
        self.progress_head = progress_head_for(model, self.config, progress_head)
        # the head is read when the selector needs it, or for score_all or score_lookahead
        self._reads_head = self.progress_head is not None and (
            self.config.score_all
            or self.config.score_lookahead
            or reads_head(selector_needs(self.selector), "progress")
            or self.config.predictor.target == "demo-progress"
        )
        self.verifier = verifier_for(model, self.config)
        ahead = self.config.score_lookahead or selector_needs(self.selector) & LOOKAHEAD_SCORES
        if ahead and not model.spec.imagines_ahead:
            raise ValueError(
                f"selector {self.config.selector!r} (or score_lookahead) imagines ahead; the backbone "
                f"{model.spec.name} does not declare imagines_ahead"
            )
        self.dims = feature_dims(model.spec)
        if store is not None and store.dims != self.dims:
            raise ValueError(
                f"the state store expects feature sizes {store.dims}, the backbone gives {self.dims}"
            )
        if store is not None and store.config != self.config.predictor:
            raise ValueError(  # the store's settings would win, and the planner's do nothing
                "the state store's predictor settings differ from this planner's: "
                f"{config_changes(store.config, self.config.predictor)}"
            )
        self.store = store or TaskStateStore(
            self.config.predictor, self.dims, seed=self.config.seed
        )
        self.task: str | None = None
        self.state: TaskState | None = None
        self.episodes = 0
        self._cache: Any = None
        self._last_real: Tensor | None = None
        self._last_action: Tensor | None = None
        self._last_state: Tensor | None = None
        self._step = 0
        self._episode_seed = 0
        self._generator = torch.Generator()
        self._fusion = FusionWeight(self.config.lambda_base, self.config.backward_eps)
        self._pending: PendingDecision | None = None
        self._updater = PredictorUpdater(self.config.predictor_update)
        self._training: list[tuple[StepRecord, Future[Trained]]] = []
        """Observed steps of the episode whose training result is not in their record yet."""
        self._trained: list[StepRecord] = []
        """Steps of the episode whose training finished and that `trained` has not returned."""

    # -- episode ----------------------------------------------------------------------------
    def reset(self, task: str, seed: int | None = None) -> None:
        """Start an episode of `task`: fresh cache and fusion weight; the task's predictor and
        buffer carry over. `seed` fixes the episode's randomness (default: derived from the
        planner seed and the episode count)."""
        if not isinstance(task, str) or not task:
            raise ValueError("task must be a non-empty string")
        if self._reads_head:
            assert self.progress_head is not None
            self.progress_head.task_index(task)  # refuses a task the head does not know
        if self.verifier is not None:
            self.verifier.task_index(task)
        self.finish_episode()  # the last episode's records are complete once a new one starts
        state = self.store.get(task)  # may refuse the task: then nothing here changes
        self.task, self.state = task, state
        self._trained = []
        self.state.episodes += 1
        self.episodes += 1
        self._episode_seed = (
            derive_seed(self.config.seed, "episode", self.episodes) if seed is None else int(seed)
        )
        self._generator = torch.Generator().manual_seed(
            derive_seed(self._episode_seed, "selection")
        )
        self._cache = self.model.reset(task)
        self._last_real = None
        self._last_action = None
        self._last_state = None
        self._step = 0
        self._fusion.reset()
        self._pending = None

    @property
    def warm(self) -> bool:
        return self.state is not None and self.state.warm

    def position(self) -> PlannerPosition:
        """Where the episode stands before an `act`, to `withdraw` to if its chunk is refused."""
        return PlannerPosition(
            cache=self._cache,
            last_real=self._last_real,
            generator=self._generator.get_state(),
            step=self._step,
        )

    def withdraw(self, position: PlannerPosition) -> None:
        """Undo the `act`s since `position`: its cache (an act commits the episode's first
        observation; backbones return a new cache from `commit`), its draws from the selection
        stream, and the pending decision. The task's predictor and buffer are only read by an
        act, so they need nothing."""
        if position.step != self._step:
            raise RuntimeError("withdraw() undoes acts, not observed steps")
        self._cache, self._last_real, self._pending = position.cache, position.last_real, None
        self._generator.set_state(position.generator)

    @property
    def cache(self) -> Any:
        """The backbone's cache: the real frames and actions committed in this episode."""
        return self._cache

    @property
    def pending(self) -> bool:
        """A decision was made and waits for its outcome (`observe`)."""
        return self._pending is not None

    @property
    def episode_seed(self) -> int:
        """The seed of the current episode (its candidate noise streams derive from it)."""
        return self._episode_seed

    @property
    def step(self) -> int:
        """Decision steps observed in this episode (the next decision's index)."""
        return self._step

    @property
    def last_real(self) -> Tensor | None:
        """[C, H, W] the last real latent frame committed (None before the first)."""
        return self._last_real

    @property
    def last_action(self) -> Tensor | None:
        """[A] the last action executed in this episode (None before the first chunk)."""
        return self._last_action

    @property
    def lam(self) -> float:
        return self._fusion.value

    def _encode(self, observation: Observation) -> tuple[Tensor, Any]:
        """E(o) of an observation's frames, after checking them against the backbone's spec, and
        the cache to commit them to (a streaming encoder's state moved past them; the history
        unchanged). Each real frame is encoded once: the audit and the commit share the latents."""
        frames, spec = observation.frames, self.model.spec
        shape = tuple(getattr(frames, "shape", ()))
        if (
            len(shape) != len(spec.frame_shape) + 1
            or shape[1:] != tuple(spec.frame_shape)
            or shape[0] < 1
        ):
            expected = ", ".join(map(str, spec.frame_shape))
            raise ValueError(f"observation frames must be [T >= 1, {expected}], got {shape}")
        latents, cache = encode_observation(self.model, self._cache, frames)
        if not torch.isfinite(latents).all():
            raise ValueError(
                "the observation's frames encode to non-finite latents (NaN or inf in the frames?)"
            )
        return latents, cache

    def _commit(self, observation: Observation, executed: Tensor | None) -> None:
        latents, cache = self._encode(observation)
        self._commit_latents(latents, cache, observation, executed)

    def _commit_latents(
        self, latents: Tensor, cache: Any, observation: Observation, executed: Tensor | None
    ) -> None:
        state = None
        if observation.state is not None:
            state = torch.as_tensor(np.asarray(observation.state), dtype=torch.float32)
            if state.shape[0] != latents.shape[0]:
                raise ValueError(
                    f"observation has {latents.shape[0]} frames but {state.shape[0]} states"
                )
        self._cache = self.model.commit(cache, latents, state, executed)
        self._last_real = latents[-1].detach()
        self._last_state = None if state is None else state[-1].clone()
        if executed is not None:
            self._last_action = executed[-1].detach().clone()

    # -- decide -------------------------------------------------------------------------------
    def act(
        self, observation: Observation | None = None, hindsight: HindsightFn | None = None
    ) -> Decision:
        """Choose the next action chunk.

        Args:
            observation: the first frame(s) of the episode; required at the first step and not
                accepted later (later frames arrive through `observe`).
            hindsight: privileged hindsight errors of every candidate (Oracle-N, analysis).

        An act that raises (a missing hook, a failing score, no finite chunk) is withdrawn
        (`withdraw`), so that a retry sees the episode as it was.
        """
        if self.task is None or self.state is None:
            raise RuntimeError("call reset(task) before act()")
        if self._pending is not None:
            raise RuntimeError("observe() the outcome of the previous decision before acting again")
        before = self.position()
        try:
            return self._act(observation, hindsight)
        except BaseException:
            self.withdraw(before)
            raise

    def _act(self, observation: Observation | None, hindsight: HindsightFn | None) -> Decision:
        assert self.state is not None  # checked by act
        if self._step == 0:
            if observation is None:
                raise ValueError("the first act() of an episode needs the initial observation")
            self._commit(observation, None)
        elif observation is not None:
            raise ValueError(
                "only the first act() of an episode takes an observation; pass later frames to observe()"
            )

        cfg = self.config
        timings: dict[str, float] = {}
        t_start = time.perf_counter()
        warm = self.state.warm
        needs: set[Score] = set(self.selector.needs(warm))
        heads = {"progress": self.progress_head, "verifier": self.verifier}
        needs |= computable(heads, warm, hindsight is not None, cfg.score_all, cfg.score_lookahead)
        if needs & PRIVILEGED_SCORES and hindsight is None:
            raise ValueError(f"selector {cfg.selector!r} needs the privileged hindsight hook")

        candidates, surprisal = sample_candidates(
            self.model,
            self._cache,
            cfg.n_candidates,
            cfg.surprisal,
            self._episode_seed,
            self._step,
            "surprisal" in needs,
            timings,
            cfg.proposal,
            cfg.proposal_samples,
        )
        scores = StepScores(
            n=cfg.n_candidates,
            surprisal=None if surprisal is None else surprisal.total,
            first=self._step == 0,
        )
        features = self._score(candidates, scores, needs, hindsight, timings)
        n = cfg.n_candidates

        lam = self._fusion.value
        choice: Choice = self.selector.choose(scores, lam, warm, self._generator, cfg.z_eps)
        explored = False
        if (
            cfg.exploration > 0
            and float(torch.rand((), generator=self._generator)) < cfg.exploration
        ):
            choice = Choice(
                index=int(torch.randint(0, n, (1,), generator=self._generator)), fused=choice.fused
            )
            explored = True
        # the float32 chunk returned: one with NaN or inf is never executed
        choice = finite_choice(choice, candidates.actions.detach().to(torch.float32))
        timings["total"] = time.perf_counter() - t_start

        record = StepRecord(
            step=self._step,
            n=n,
            selector=cfg.selector,
            phase="post-warm" if warm else "pre-warm",
            lam=lam,
            chosen=choice.index,
            explored=explored,
            scores={
                **{name: _list(scores.find(name)) for name in SCORES},
                "surprisal_stderr": _list(surprisal.stderr) if surprisal is not None else None,
                "fused": _list(choice.fused),
            },
            timings=timings,
        )
        self._pending = PendingDecision(record=record, candidates=candidates, features=features)
        # a deferred update trains on the last label now that this step has scored: while the
        # chunk executes
        self._updater.release()
        actions = candidates.actions[choice.index].detach().to(torch.float32).numpy()
        return Decision(actions=actions, record=record, candidates=candidates)

    def _score(
        self,
        candidates: Candidates,
        scores: StepScores,
        needs: set[Score],
        hindsight: HindsightFn | None,
        timings: dict[str, float],
    ) -> Features:
        """Fill in the scores beyond surprisal that the step needs; returns the features phi."""
        assert self.state is not None and self.task is not None
        assert self._last_real is not None  # committed before every act
        context = DecisionContext(
            candidates=candidates,
            task=self.task,
            last_real=self._last_real,
            last_action=self._last_action,
            progress_head=self.progress_head,
            verifier=self.verifier,
            last_state=self._last_state,
            model=self.model,
            cache=self._cache,
            seed=self._episode_seed,
            step=self._step,
            lookahead_chunks=self.config.lookahead_chunks,
            effort_eps=self.config.effort_eps,
            coherence_actions=self.config.coherence_actions,
        )
        compute_context_scores(context, scores, needs, timings)
        t0 = time.perf_counter()
        features = candidate_features(candidates, self._last_real)
        timings["features"] = time.perf_counter() - t0
        if "predictor" in needs:
            # a deferred update's training, run while the last chunk executed, ends here
            timings["predictor_wait"] = self._updater.wait()
            self._collect()
            t0 = time.perf_counter()
            scores.set("predictor", self.state.score(features))
            timings["predictor_score"] = time.perf_counter() - t0
        if needs & PRIVILEGED_SCORES and hindsight is not None:
            compute_privileged_scores(hindsight, candidates, scores, needs, timings)
        return features

    # -- audit and learn ------------------------------------------------------------------------
    def observe(
        self,
        observation: Observation,
        executed_actions: np.ndarray | Tensor | None = None,
        trailing: bool = False,
    ) -> StepRecord:
        """Audit the last decision against the real key frames it produced, and learn from it.

        Args:
            observation: the K real key frames observed while the chunk ran (fewer if the
                episode ended early), with their proprioception if the backbone takes it.
            executed_actions: [L', A] the actions actually executed (default: the whole chosen
                chunk).
            trailing: the frames are the chunk's last key frames, not its first (a client that
                reports only the observation after the whole chunk, as openpi's do); the key
                frames before them are masked in the audit, as those after an early end are.

        Returns:
            The decision's record, completed with the backward errors and training loss.
        """
        if self._pending is None:
            raise RuntimeError("observe() needs a decision from act() first")
        pending = self._pending
        record = pending.record
        chosen = pending.candidates.actions[record.chosen]
        if executed_actions is None:
            executed = chosen.detach().to(torch.float32)
        else:
            executed = torch.as_tensor(np.asarray(executed_actions), dtype=torch.float32)
            if (
                executed.ndim != 2
                or executed.shape[1] != chosen.shape[1]
                or not 1 <= executed.shape[0] <= chosen.shape[0]
            ):
                raise ValueError(
                    f"executed_actions must be [L', {chosen.shape[1]}] with 1 <= L' <= {chosen.shape[0]}, "
                    f"got {tuple(executed.shape)}"
                )
        t0 = time.perf_counter()
        latents, cache = self._encode(observation)
        video = pending.candidates.video.detach()
        errors = frame_errors(video, latents.detach(), trailing)  # [N, K]
        mine = errors[record.chosen]
        b = float(torch.nanmean(mine))
        audit_seconds = time.perf_counter() - t0
        assert self.state is not None
        rows = None
        if self.config.train_predictor:
            progress = None
            if self.progress_head is not None and self._last_real is not None:
                progress = (self.progress_head, self.state.task, self._last_real, latents.detach())
            rows = step_labels(
                self.config.predictor, pending.features, errors, record.chosen, progress, trailing
            )
        # every check (and the backbone's commit) before the online state changes: an
        # observation refused here can be sent again without its label or its error counting twice
        self._commit_latents(latents, cache, observation, executed)
        self._pending = None
        self._step += 1
        next_lam = self._fusion.update(b)
        record.timings["audit"] = audit_seconds
        record.frame_errors = _list(mine)
        record.all_frame_errors = [_list(row) for row in errors]  # type: ignore[misc]
        record.backward_error = b
        record.next_lam = next_lam
        if rows is not None and rows[0].n:  # inline: trained here; deferred: after the next act
            self._training.append((record, self._updater.label(self.state, *rows)))
            self._collect()
        return record

    def settle(self) -> None:
        """Wait for the predictor's trainings in the background (a deferred update), so that the
        records `observe` returned hold their training loss and time (all but those still owed:
        see `finish_episode`)."""
        try:
            self._updater.wait()
        finally:
            self._collect()

    def finish_episode(self) -> None:
        """The episode is over: run the trainings a deferred update still owes, and wait for
        every training, so that all its records are complete. (The next `reset` does the same;
        nothing is decided in between, so the choices do not depend on whether this is called.)"""
        try:
            self._updater.flush()
        finally:
            self._collect()

    def trained(self, wait: bool = False) -> list[StepRecord]:
        """The records of this episode whose training has finished since the last call, each
        once (with `wait`: after `finish_episode`, so every one)."""
        if wait:
            self.finish_episode()
        else:
            self._collect()
        done, self._trained = self._trained, []
        return done

    def _collect(self) -> None:
        """Write the results of finished trainings into their records, on the planner's thread.
        A failed training's record keeps no loss (its error is raised by `settle` or `act`)."""
        waiting = []
        for record, result in self._training:
            if not result.done():
                waiting.append((record, result))
            elif result.exception() is None:
                trained = result.result()
                record.timings["predictor_train"] = trained.seconds
                record.train_loss = trained.loss
                self._trained.append(record)
        self._training = waiting

    def save_state(self) -> None:
        """Persist the online state of every task this planner's store holds (if it has a directory)."""
        self.store.save()
