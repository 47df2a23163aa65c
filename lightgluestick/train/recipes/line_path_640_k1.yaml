# The line path of the last layer alone from cached trunk states (a step is a fraction of k = 3's): more
# steps in the same sitting. 800 pairs (trunk_pairs), 4 epochs; lr flat to step 400, then /10 every 267.
#   lightgluestick train fit --recipe line_path_640_k1 --resume auto
base: line_path_640
line_path_layers: 1
epochs: 10
max_steps: 800
lr_decay_start: 400
lr_exp_div_10: 267
output_dir: runs/line_path_640_k1
