# Train the estimator F: measurement (13) at 100 Hz -> force map (37 taxels, N).
# Used by hmpc.train.train_from_recipe (the `hmpc` CLI). kind, dataset and out_dir are
# required; every other key is optional (defaults: hmpc.train.default_config) and unknown
# keys are an error. Paths are relative to the working directory.
kind: estimator
dataset: data/dressing          # directory of chunk_*/ memory-mapped TensorDicts, or a list
held_out_participants: recipes/participants.yaml  # refuse data on these arms (null: no check)
out_dir: outputs/train/estimator
seed: 0                         # weight init and mini-batch order
init_from: null                 # a checkpoint to fine-tune (weights and normalisers); null: fresh
device: cpu
model:
  hidden_size: 50               # paper: 3 LSTM layers x 50 cells, linear head
  num_layers: 3
  input_std_floor: 1.0e-3       # smallest std of a measurement channel (its units)
  target_std_floor: 5.0e-2      # N: taxels that (almost) never see force in training
split:                          # by trial; by_participant needs a `participant` entry
  val_fraction: 0.1             # early stopping
  test_fraction: 0.1            # held out for hmpc.eval.metrics
  by_participant: false
  anthropometry_groups: 0       # k > 0: hold out whole body types (k-means of the arms' sizes)
  seed: 0                       # keep equal to the predictor's so both hold out the same trials
optim:
  lr: 1.0e-3                    # Adam
  weight_decay: 0.0
  batch_size: 32                # whole trials per mini-batch
  grad_clip: 1.0                # max gradient norm
train:
  max_epochs: 200
  patience: 15                  # epochs without a better validation loss before stopping
  min_delta: 0.0
  resume: true                  # continue from out_dir/train_state.pt when the recipe matches
log:
  logger: wandb                 # offline run in out_dir/wandb; "none": only out_dir/log.jsonl
  exp_name: estimator
  progress: true                # tqdm bars
