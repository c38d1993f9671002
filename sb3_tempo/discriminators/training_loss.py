"""The training half of :class:`~sb3_tempo.discriminators.TempoDiscriminator`: normaliser
fitting, the objective's loss with its regularisers, and the logged batch statistics.

A mixin: it reads the host's heads, nets, normalisers, level weights and objective.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from sb3_tempo.discriminators.base import ClipIndices
from sb3_tempo.discriminators.heads import assemble_levels, head_inputs
from sb3_tempo.discriminators.nets import add_weight_decay_gradients, regularisation


class AdversarialTraining:
    """Training methods shared by the hierarchy's implementations (see the module docstring)."""

    @torch.no_grad()
    def update_normalizers(self, states: np.ndarray | torch.Tensor, clip_indices: ClipIndices = None) -> None:
        """Fit every head's running mean/std on windows ``(B, >= max_window, state_size)`` (each
        routed head on its clips' windows). Pass reference and policy windows together."""
        x = self._check_states(states, "states")
        clips = self._check_clips(clip_indices, x.shape[0], "clip_indices")
        source = self._window_source(x)
        for head in self.heads:
            rows = head.rows(clips)
            if rows is None or rows.size:
                self.normalizers[head.name].update(source(rows, head.window))

    # ------------------------------------------------------------------ training
    def loss(
        self,
        ref_states: np.ndarray | torch.Tensor,
        policy_states: np.ndarray | torch.Tensor,
        ref_clips: ClipIndices = None,
        policy_clips: ClipIndices = None,
        update_weights: bool | None = None,
        penalty_scale: float = 1.0,
        weight_decay_in_loss: bool = True,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Return the discriminator loss and statistics for one batch of each kind.

        The objective's loss (BCE on the combined ``D`` by default) plus the enabled
        regularisers; each routed head is trained only on its clips' windows.

        :param ref_states: ``(B_ref, >= max_window, state_size)`` reference windows.
        :param policy_states: ``(B_pol, >= max_window, state_size)`` policy windows.
        :param ref_clips: clip of each reference window; :param policy_clips: of each policy window.
        :param update_weights: feed the batch's separations to ``"separation"`` weights; default:
            when training (train mode and gradients enabled).
        :param penalty_scale: multiplies the gradient penalty's weight; 0 leaves the penalty out
            (lazy regularisation passes ``k`` on every k-th update and 0 between).
        :param weight_decay_in_loss: ``False`` leaves ``weight_decay``'s term out of the returned
            loss (not out of the ``disc_loss`` statistic) for a caller that adds its gradient after
            ``backward`` with :meth:`add_weight_decay_gradients`, as
            :class:`~sb3_tempo.training.DiscriminatorTrainer` does.
        :return: the scalar loss and floats: ``disc_loss``, ``bce`` (or ``lsq``), ``d_ref``,
            ``d_policy``, ``d_<name>_ref``, ``d_<name>_policy``, ``weight_<name>``, ``accuracy``,
            ``grad_penalty`` / ``logit_reg`` / ``weight_decay`` when enabled, and
            ``clip_<i>_d_ref`` / ``clip_<i>_d_policy`` for each clip in the batch when clips are given.
        """
        ref = self._check_states(ref_states, "ref_states")
        pol = self._check_states(policy_states, "policy_states")
        n_ref, batch = ref.shape[0], ref.shape[0] + pol.shape[0]
        ref_c = self._check_clips(ref_clips, n_ref, "ref_clips")
        pol_c = self._check_clips(policy_clips, pol.shape[0], "policy_clips")
        if (ref_c is None) != (pol_c is None):
            raise ValueError("ref_clips, policy_clips: pass clip indices for both batches or for neither")
        clips = None if ref_c is None else np.concatenate([ref_c, pol_c])
        # One pass over reference and policy together: half the matrix calls of two passes.
        inputs = head_inputs(self.heads, self.normalizers, self._window_source(torch.cat([ref, pol])), clips)
        # The penalty needs gradients; under torch.no_grad (statistics only) it is left out.
        if not (math.isfinite(penalty_scale) and penalty_scale >= 0):
            raise ValueError(f"penalty_scale: expected a finite number >= 0, got {penalty_scale!r}")
        penalise = self.grad_penalty > 0 and penalty_scale > 0 and torch.is_grad_enabled()
        if penalise:
            inputs = [(head, rows, value.detach().requires_grad_(True)) for head, rows, value in inputs]
        # float32 logits: under bfloat16 autocast the nets' products run in bfloat16, the loss not
        head_logits = [(head, rows, self.nets[head.name](value).float()) for head, rows, value in inputs]
        logits = assemble_levels(self.level_names, batch, head_logits)
        ref_logits = {name: value[:n_ref] for name, value in logits.items()}
        pol_logits = {name: value[n_ref:] for name, value in logits.items()}
        weights = self.level_weighting
        objective_loss = self.objective.loss(ref_logits, pol_logits, self.level_names, weights.tensor(), weights.log_tensor())
        total = objective_loss
        stats: dict[str, float] = {}
        if penalise:
            penalty = self._gradient_penalty(inputs, head_logits, n_ref)
            total = total + self.grad_penalty * penalty_scale * penalty
            stats["grad_penalty"] = float(penalty.detach())
        total = total + regularisation(self.nets.values(), self.logit_reg, self.weight_decay, stats, weight_decay_in_loss)
        logged_total = total  # disc_loss: with the weight decay's term either way
        if not weight_decay_in_loss and "weight_decay" in stats:
            logged_total = total.detach() + self.weight_decay * stats["weight_decay"]
        with torch.no_grad():
            ref_out = self._outputs({k: v.detach() for k, v in ref_logits.items()})
            pol_out = self._outputs({k: v.detach() for k, v in pol_logits.items()})
        stats.update(self._batch_stats(ref_out, pol_out, logged_total, objective_loss))
        if ref_c is not None:
            for side, out, side_clips in (("ref", ref_out, ref_c), ("policy", pol_out, pol_c)):
                d = out["d"].cpu().numpy()
                for clip in np.unique(side_clips).tolist():
                    stats[f"clip_{clip}_d_{side}"] = float(d[side_clips == clip].mean())
        if update_weights is None:
            update_weights = self.training and torch.is_grad_enabled()
        if update_weights and self.weighting == "separation":
            self.update_level_weights([stats[f"d_{n}_ref"] - stats[f"d_{n}_policy"] for n in self.level_names])
        for name, lam in zip(self.level_names, self.current_weights()):
            stats[f"weight_{name}"] = lam
        return total, stats

    def add_weight_decay_gradients(self) -> None:
        """Add the gradient of ``weight_decay``'s term to the nets' weights' ``.grad`` (after
        ``backward`` of a :meth:`loss` taken with ``weight_decay_in_loss=False``)."""
        add_weight_decay_gradients(self.nets.values(), self.weight_decay)

    def _gradient_penalty(self, inputs, head_logits, n_ref: int) -> torch.Tensor:
        """Per level, the mean over reference rows of ``||d logit / d x||^2`` of the head that scored each row."""
        masks = [torch.as_tensor(np.arange(n) if rows is None else rows, device=self.device) < n_ref
                 for (_, rows, _), n in zip(inputs, (len(v) for _, _, v in inputs))]  # fmt: skip
        grads = torch.autograd.grad(
            [logit[mask].sum() for (_, _, logit), mask in zip(head_logits, masks)],
            [value for _, _, value in inputs],
            create_graph=True,
        )  # rows are independent: the policy rows' gradients are zero and are left out
        return sum(g[mask].square().sum() for g, mask in zip(grads, masks)) / max(n_ref, 1)

    def _batch_stats(self, ref_out, pol_out, total: torch.Tensor, objective_loss: torch.Tensor) -> dict[str, float]:
        stats = {
            "disc_loss": float(total.detach()),
            self.objective.loss_key: float(objective_loss.detach()),
            "d_ref": float(ref_out["d"].mean()),
            "d_policy": float(pol_out["d"].mean()),
        }
        for name in self.level_names:
            stats[f"d_{name}_ref"] = float(ref_out[f"d/{name}"].mean())
            stats[f"d_{name}_policy"] = float(pol_out[f"d/{name}"].mean())
        threshold = self.objective.threshold
        correct = (ref_out["d"] > threshold).sum() + (pol_out["d"] < threshold).sum()
        stats["accuracy"] = float(correct) / max(ref_out["d"].numel() + pol_out["d"].numel(), 1)
        return stats
