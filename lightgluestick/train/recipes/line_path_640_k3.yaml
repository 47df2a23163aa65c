# The line path of the last three layers from cached trunk states. 800 pairs (trunk_pairs), 1.6 epochs;
# lr flat to step 160, then /10 every 107.
#   lightgluestick train fit --recipe line_path_640_k3 --resume auto
base: line_path_640
line_path_layers: 3
epochs: 4
max_steps: 320
lr_decay_start: 160
lr_exp_div_10: 107
output_dir: runs/line_path_640_k3
