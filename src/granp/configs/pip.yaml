# PiP (Song et al., ECCV 2020), as its code: Adam, learning rate 0.001, batch 64, gradient norm
# clipped at 10, 5 epochs of MSE pre-training then 10 epochs of NLL; target fusion (use_fusion) on.
model: pip
lr: 0.001
batch_size: 64
max_epochs: 15
grad_clip: 10.0
options:
  input_embedding: 32
  encoder_size: 64
  decoder_size: 128
  dyn_embedding: 32
  conv1_filters: 64
  conv2_filters: 16
  fusion: true
  fuse_enc_size: 112
  pretrain_epochs: 5
  decoding: cv_residual  # the original: absolute
