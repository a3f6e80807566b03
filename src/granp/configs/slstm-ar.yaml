# Social LSTM as Alahi et al. (CVPR 2016) built it, autoregressive (Table I's S-LSTM is
# slstm.yaml): learning rate 0.003 (the paper's RMSprop; the harness uses Adam),
# embeddings 64, hidden 128. The paper gives no batch size or clipping; batch 128 and clipping at 10 as the CS-LSTM comparison on highways.
model: slstm-ar
lr: 0.003
batch_size: 128
max_epochs: 100
grad_clip: 10.0
options:
  embedding: 64
  social_embedding: 64
  hidden: 128
  decoding: cv_residual  # the paper: absolute
