"""granp-paper: GRANP as the paper decodes it, registered as its own model (its own Table I column).

The paper's decoder outputs z-scored absolute future positions ("we use the z-score
method for normalization"); here each future step has its own mean and scale
(`decoding: absolute_per_step`, granp.models.decoding), since one z-score pooled over
all 25 steps asks the network for the 1 s position to a few thousandths of the 5 s
spread. Context as the paper reads it: random training pairs (`context: paper`), and one
Gaussian per future step (`modes: 1`).
`granp` itself decodes around constant velocity (`decoding: cv_residual`).
"""

from __future__ import annotations

from dataclasses import dataclass

from granp.models.granp import GRANP
from granp.models.granp_options import GranpOptions


@dataclass
class GranpPaperOptions(GranpOptions):
    decoding: str = "absolute_per_step"
    context: str = "paper"
    spread_from: str = "all"  # the paper's decoder reads [r*, H, z] for the mean and the spread
    prior_nll_weight: float = 0.0  # the paper trains on the ELBO alone
    modes: int = 1  # the paper's one bivariate Gaussian per future step


class GRANPPaper(GRANP):
    Options = GranpPaperOptions
