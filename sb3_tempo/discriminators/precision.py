"""Scoring precision: where bfloat16 pays, and the cached bfloat16 copies of the nets.

Training always runs in float32; batched scoring may run the MLPs on bfloat16 copies of
their weights. The copies are refreshed when the weights may have changed: after
:meth:`ScoringCopies.invalidate` (which whoever steps the discriminator's optimiser calls,
see :meth:`sb3_tempo.discriminators.Discriminator.invalidate_scoring_cache`), a
``load_state_dict``, a device move, or any in-place edit that torch versions.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn

from sb3_tempo.configs import SCORE_DTYPES


def has_native_bfloat16(device: str | torch.device = "cpu") -> bool:
    """Return whether ``device`` multiplies bfloat16 matrices in hardware.

    True for an NVIDIA GPU of compute capability 8.0 or later (Ampere on), an AMD GPU, and a
    CPU with AMX-BF16 or AVX-512 BF16 (through oneDNN). Elsewhere bfloat16 is emulated,
    slower than float32 and pointless.

    :param device: the torch device that scores.
    """
    device = torch.device(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            return False
        if torch.version.hip:
            return True
        index = device.index if device.index is not None else torch.cuda.current_device()
        return torch.cuda.get_device_capability(index)[0] >= 8
    if device.type != "cpu" or not torch.backends.mkldnn.is_available():
        return False
    # Private helpers (present since torch 2.1); a torch without them gets float32.
    checks = [getattr(torch.cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    return any(bool(check()) for check in checks if check is not None)


def resolve_score_dtype(dtype: str, device: str | torch.device = "cpu") -> str:
    """Return the precision scoring with ``dtype`` uses on ``device``: ``"float32"`` or ``"bfloat16"``.

    ``"auto"`` is ``"bfloat16"`` where :func:`has_native_bfloat16` holds (where it is several
    times faster) and ``"float32"`` elsewhere; the other two are returned as they are.

    :param dtype: one of :data:`SCORE_DTYPES`.
    :param device: the torch device that scores.
    """
    if dtype not in SCORE_DTYPES:
        raise ValueError(f"dtype: expected one of {', '.join(SCORE_DTYPES)}, got {dtype!r}")
    if dtype != "auto":
        return dtype
    return "bfloat16" if has_native_bfloat16(device) else "float32"


class ScoringCopies:
    """bfloat16 copies of a module's nets for scoring, refreshed in place when the weights may have changed.

    A refresh casts the weights into the existing copies; building new ones costs about four
    times as much, and casting on every call about a quarter of the scoring time. The
    copies are never in ``state_dict`` and never trained; owners drop them when pickled.
    """

    def __init__(self) -> None:
        self._version = 0
        self._key: tuple | None = None
        self._layout: dict | None = None
        self._copies: dict[str, nn.Module] = {}

    def invalidate(self) -> None:
        """Mark the weights as changed (e.g. after an optimiser step: fused optimisers do not
        bump the parameters' versions)."""
        self._version += 1

    def get(self, nets: nn.ModuleDict) -> dict[str, nn.Module]:
        """Return up-to-date bfloat16 copies of ``nets`` (name -> module)."""
        key = (self._version, tuple((p.data_ptr(), p._version) for p in nets.parameters()))
        if key == self._key:
            return self._copies
        layout = {name: [(p.shape, p.device) for p in net.parameters()] for name, net in nets.items()}
        if layout == self._layout:
            with torch.no_grad():
                for name, net in nets.items():
                    for target, source in zip(self._copies[name].parameters(), net.parameters()):
                        target.copy_(source)
        else:
            self._copies = {name: copy.deepcopy(net).to(torch.bfloat16).eval() for name, net in nets.items()}
            self._layout = layout
        self._key = key
        return self._copies
