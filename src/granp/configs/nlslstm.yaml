# NLS-LSTM (Messaoud et al., IV 2019): CS-LSTM's sizes and training schedule (Adam 0.001,
# batch 128, 5 MSE then 3 NLL epochs, clipping at 10) with non-local social pooling.
model: nlslstm
lr: 0.001
batch_size: 128
max_epochs: 8
grad_clip: 10.0
options:
  encoder_size: 64
  decoder_size: 128
  input_embedding: 32
  dyn_embedding: 32
  local_filters: 64
  attention_dim: 64
  heads: 4
  pretrain_epochs: 5
  decoding: cv_residual  # the original: absolute
