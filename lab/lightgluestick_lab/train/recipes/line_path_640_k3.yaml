# The line path of the last three layers from cached trunk states. 1200 pairs (trunk_pairs), 360 steps
# (1.2 epochs); lr flat to step 180, then /10 every 120.
#   lightgluestick train fit --recipe line_path_640_k3 --resume auto
base: line_path_640
line_path_layers: 3
epochs: 2
max_steps: 360
lr_decay_start: 180
lr_exp_div_10: 120
output_dir: runs/line_path_640_k3
