# GRANP as the paper decodes it (absolute positions, z-scored per future step) with the paper's
# context set (random training pairs) and optimiser (Adam, learning rate 5e-4, batch 128);
# `granp` (granp.yaml) decodes around constant velocity instead.
model: granp-paper
lr: 0.0005
batch_size: 128
options:
  decoding: absolute_per_step
  context: paper
