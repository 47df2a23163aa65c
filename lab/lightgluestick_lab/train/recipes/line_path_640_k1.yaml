# The line path of the last layer alone from cached trunk states (a step costs a fraction of k = 3's, so
# more steps fit in the same time). 1200 pairs (trunk_pairs), 1000 steps (3.3 epochs); lr flat to step 500,
# then /10 every 333. A new run continues from a candidate file with a fresh optimiser and a warm-up:
#   lightgluestick train fit --recipe line_path_640_k1 --init-from candidates/line_path.pth lr_warmup=20
base: line_path_640
line_path_layers: 1
epochs: 4
max_steps: 1000
lr_decay_start: 500
lr_exp_div_10: 333
output_dir: runs/line_path_640_k1
