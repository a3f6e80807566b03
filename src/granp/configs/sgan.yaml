# Social GAN (Gupta et al., CVPR 2018): Adam, learning rate 0.001 (generator and
# discriminator), batch 64, 200 epochs, variety loss with k = 20; the code clips the
# generator's gradient norm at 1.5 (here: the norm over both networks).
model: sgan
lr: 0.001
batch_size: 64
max_epochs: 200
grad_clip: 1.5
options:
  embedding: 16
  encoder_hidden: 16
  decoder_hidden: 32
  mlp_dim: 64
  bottleneck_dim: 32
  noise_dim: 8
  best_k: 20
  eval_samples: 20
  decoding: cv_residual  # the original: displacement
