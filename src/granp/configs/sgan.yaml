# Social GAN (Gupta et al., CVPR 2018), trained as its code (scripts/train.py, run_traj.sh):
# two Adam optimisers at learning rate 0.001, 2 discriminator steps then 1 generator step (one
# batch each), the generator's gradient norm clipped at 1.5, variety loss with k = 20 (paper),
# batch 64 (paper), 200 epochs; best checkpoint by validation ADE (granp.training.lit_gan).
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
  l2_weight: 1.0
  d_steps: 2
  g_steps: 1
  eval_samples: 20
  decoding: cv_residual  # the original: displacement
