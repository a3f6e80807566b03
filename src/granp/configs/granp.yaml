# GRANP as this project trains it: TrainConfig's optimiser (Adam, learning rate 5e-4, batch 128) and
# GranpOptions' defaults (scene context, the mixture decoder with 3 modes), plus a held-out spread scale:
# the last 15 % of each recording's training vehicles are kept out of training and the spread is stretched
# per future step to cover 0.95 of them. Without it the 95 % regions cover about 0.90 at 4-5 s on unseen
# traffic; with it 0.943-0.951 at 1-5 s on Table I's test split, at the same RMSE:
# docs/experiments/2026-12-25-recalibrating-the-spread.md
model: granp
spread_holdout: 0.15
