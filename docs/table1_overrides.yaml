# `granp benchmark --overrides` for the shipped Table I (docs/benchmark.md).
# The common budget there is about one epoch of the training split; the originals' MSE
# pre-training schedules are longer than that (CS-LSTM's code: 5 of 8 epochs, PiP's: 5 of 15),
# so they would never reach the likelihood loss. Here every model trains on its likelihood from
# the first step (their decoding, cv_residual, starts at constant velocity, so there is no
# badly scaled start for the pre-training to fix).
slstm:
  options: {pretrain_epochs: 0}
cslstm:
  options: {pretrain_epochs: 0}
nlslstm:
  options: {pretrain_epochs: 0}
pip:
  options: {pretrain_epochs: 0}
# The table was run before GRANP's defaults became spread_from: h_z, scene_range_m: 100 and
# prior_nll_weight: 1 (docs/model.md); these pin the options it was run with, so the
# command reproduces it.
granp:
  options: {spread_from: all, scene_range_m: 300, prior_nll_weight: 0.0}
