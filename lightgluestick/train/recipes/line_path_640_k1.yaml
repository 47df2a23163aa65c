# The line path of the last layer alone from cached trunk states (a step is a fraction of k = 3's): more
# steps in the same sitting. lr flat to step 600, then /10 every 400.
#   lightgluestick train fit --recipe line_path_640_k1 --resume auto
base: line_path_640
line_path_layers: 1
epochs: 5
max_steps: 1200
lr_decay_start: 600
lr_exp_div_10: 400
output_dir: runs/line_path_640_k1
