# Train the predictor G: (measurement x_t, held action) -> x_{t+1..t+20}, once per decision.
# Used by hmpc.train.train_from_recipe (the `hmpc` CLI). kind, dataset and out_dir are
# required; every other key is optional (defaults: hmpc.train.default_config) and unknown
# keys are an error. Paths are relative to the working directory.
kind: predictor
dataset: data/dressing          # directory of chunk_*/ memory-mapped TensorDicts, or a list
held_out_participants: recipes/participants.yaml  # refuse data on these arms (null: no check)
out_dir: outputs/train/predictor
seed: 0                         # weight init and mini-batch order
init_from: null                 # a checkpoint to fine-tune (weights and normalisers); null: fresh
device: cpu
model:
  hidden_size: 50               # paper: 3 LSTM layers x 50 cells, linear head
  num_layers: 3
  input_std_floor: 1.0e-3       # smallest std of a measurement channel (its units)
  target_std_floor: 1.0e-3      # smallest std of a measurement change (its units)
  dropout: 0.0                  # between the LSTM layers, while training only
split:                          # by trial; by_participant needs a `participant` entry
  val_fraction: 0.1             # early stopping
  test_fraction: 0.1            # held out for hmpc.eval.metrics
  by_participant: false
  anthropometry_groups: 0       # k > 0: hold out whole body types (k-means of the arms' sizes)
  seed: 0                       # keep equal to the estimator's so both hold out the same trials
optim:
  lr: 1.0e-3                    # Adam
  weight_decay: 0.0
  batch_size: 8                 # trials (decision-step sequences) per mini-batch
  grad_clip: 1.0                # max gradient norm
train:
  max_epochs: 400
  patience: 30                  # epochs without a better validation loss before stopping
  min_delta: 0.0
  resume: true                  # continue from out_dir/train_state.pt when the recipe matches
loss:
  channel_weights:              # weight of each channel group in the (normalised) MSE
    position: 1.0
    velocity: 1.0
    yaw: 1.0
    force: 1.0
    torque: 1.0
  force_underforecast_weight: 0.0  # kappa: extra loss on forecasting |F| too low (0: plain MSE)
  max_skipped_blocks: 0.2       # refuse data whose action changes inside more blocks than this
                                # (G skips them; the exploration guard changes ~5-10 %)
log:
  logger: wandb                 # offline run in out_dir/wandb; "none": only out_dir/log.jsonl
  exp_name: predictor
  progress: true                # tqdm bars
