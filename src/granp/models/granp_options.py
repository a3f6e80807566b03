"""GRANP's options: the paper's hyperparameters and every choice where the paper is silent (see docs/model.md)."""

from __future__ import annotations

from dataclasses import dataclass

from granp.core.options import at_least, check_types, positive, require
from granp.models.decoder import SPREAD_FROM
from granp.models.decoding import check_decoding
from granp.models.granp_compat import SAVED_BEFORE, upgrade_options

# The parts `granp evaluate --ablate` can knock out.
ABLATIONS = ("deterministic", "latent", "context")


@dataclass
class GranpOptions:
    hidden: int = 64  # paper: 64
    heads: int = 4  # paper's sensitivity grid: 2, 4, 8
    sigma_floor: float = 0.05  # lower bound of the predicted sigma, in units of the decoder's scale
    z_sigma_min: float = 0.1  # lower bound of sigma of q(z | .)
    decoding: str = (
        "cv_residual"  # absolute (the paper) | absolute_per_step | displacement | cv_residual (granp.models.decoding)
    )
    context_size: int = 32  # context pairs per training batch (taken from the same training batch)
    eval_context_size: int = 256  # fixed context set from the training split for validation and evaluation
    z_samples: int = 8  # z samples for the sample-averaged NLL at evaluation
    kl_weight: float = 1.0
    # Weight of a second NLL term: the prediction with z at the mean of q(z | C), the one evaluation makes.
    # The ELBO alone fits the decoder with z ~ q(z | C u T), which has seen the targets' futures, so with an
    # informative latent path (KL of nats per scene) its spread is too narrow once those futures are unknown.
    # 1.0 won on validation: docs/experiments/2026-12-15-training-for-the-prediction-evaluation-makes.md
    prior_nll_weight: float = 1.0
    context: str = "scene"  # paper | scene | similar (see the module docstring); scene won on validation
    scene_window_s: float = 10.0  # scene: reference steps of the windows reach this far back from t
    scene_ref_every_s: float = 2.0  # scene: spacing of the reference steps
    scene_range_m: float = 100.0  # scene: a target attends to windows within this longitudinal distance
    scene_max_pairs: int = 256  # scene: windows per scene at most
    scene_targets: int = 16  # scene: targets per scene in a training batch at most
    similar_k: int = 32  # similar: nearest training pairs per target
    similar_bank: int = 8192  # similar: training pairs in the bank (stored in the checkpoint)
    # scene / similar: which paths read the windows' observed constant-velocity residuals: "both", or
    # "latent" (the deterministic path then sees where the windows' vehicles were and went before k, not
    # their errors, so how predictable traffic is now reaches the decoder through z alone)
    residuals_to: str = "both"
    # which inputs the decoder's spread reads: "all" ([r*, H, z], as its mean), or "h_z" (H and z: what the
    # context says about how unpredictable traffic is now reaches the spread through z alone)
    spread_from: str = "h_z"
    # scene: the deterministic path reads only the windows whose reference step is at most this many seconds
    # before t (None: all of scene_window_s); the latent path still pools them all, so how traffic here
    # deviated from constant velocity over the whole window (the older windows' 5 s futures) reaches the
    # decoder through z alone, while r* reads where the vehicles around the target are and what they just did
    deterministic_window_s: float | None = None
    # Futures per step: 1, the paper's one bivariate Gaussian; K > 1, a mixture of K whose weights (one set
    # per target), means and spreads read r*, H_T and z (granp.models.decoder.MixtureDecoder). 3 (keep the
    # lane, move over left or right) won the converged validation NLL by 0.87 nats against 1:
    # docs/experiments/2026-12-22-mixture-decoder-on-validation.md
    modes: int = 3

    def __post_init__(self):
        check_types(self)
        at_least(self, 1, "modes", "hidden", "heads", "context_size", "eval_context_size", "z_samples", "scene_max_pairs",
                 "scene_targets", "similar_k", "similar_bank")  # fmt: skip
        positive(self, "sigma_floor", "z_sigma_min", "scene_window_s", "scene_ref_every_s", "scene_range_m")
        require(self, "kl_weight", self.kl_weight >= 0, "0 or positive")
        require(self, "prior_nll_weight", self.prior_nll_weight >= 0, "0 or positive")
        require(self, "heads", self.hidden % self.heads == 0, f"a divisor of hidden ({self.hidden})")
        check_decoding(self.decoding)
        require(self, "spread_from", self.spread_from in SPREAD_FROM, f"one of {', '.join(SPREAD_FROM)}")
        w = self.deterministic_window_s
        require(self, "deterministic_window_s", w is None or w > 0, "positive or null")

    # Backward compatibility (granp.models.granp_compat): options a checkpoint may lack (saved before they existed), and
    # the old name of `decoding`.
    SAVED_BEFORE = SAVED_BEFORE
    upgrade = staticmethod(upgrade_options)
