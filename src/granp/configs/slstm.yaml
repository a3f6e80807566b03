# S-LSTM as the CS-LSTM paper compares it (Deo & Trivedi, CVPRW 2018): CS-LSTM's encoder-decoder
# with fully connected social pooling and a uni-modal decoder; CS-LSTM's schedule (Adam 0.001,
# batch 128, clipping at 10, 5 MSE then 3 NLL epochs). Alahi's autoregressive model: slstm-ar.yaml.
model: slstm
lr: 0.001
batch_size: 128
max_epochs: 8
grad_clip: 10.0
options:
  encoder_size: 64
  decoder_size: 128
  input_embedding: 32
  dyn_embedding: 32
  social_fc: 80
  pretrain_epochs: 5
  decoding: cv_residual  # the original: absolute
