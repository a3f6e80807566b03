# CS-LSTM (Deo & Trivedi, CVPRW 2018), as its code: Adam, learning rate 0.001, batch 128,
# gradient norm clipped at 10, 5 epochs of MSE pre-training then 3 epochs of NLL.
model: cslstm
lr: 0.001
batch_size: 128
max_epochs: 8
grad_clip: 10.0
options:
  encoder_size: 64
  decoder_size: 128
  input_embedding: 32
  dyn_embedding: 32
  conv1_filters: 64
  conv2_filters: 16
  pretrain_epochs: 5
  decoding: cv_residual  # the original: absolute
