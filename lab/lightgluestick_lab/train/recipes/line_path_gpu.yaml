# The line-path run on a lent CUDA device, from the caches of the CPU recipe line_path_640 (the
# 1200 training pairs and their trunk states for k = 1 and 3). One prepared command trains for a given
# number of seconds (the step cost measured first, the lr schedule scaled to the steps it buys) and writes
# a candidate that the CPU then calibrates and gates (docs/training.md, "A timed sitting"):
#   lightgluestick train sitting --recipe line_path_gpu --seconds 480 --init-from candidates/line_path.pth \
#       --out runs/line_path_gpu/candidate.pth
# On a machine without the caches, --build makes them there first (the export's time counts).
base: line_path_640
line_path_layers: 1         # the k of candidates/line_path.pth, so that --init-from continues it
trunk_pairs: 1200
batch_size: 16
num_workers: 4
num_threads: null
lr_warmup: 20
save_every: 100
log_every: 20
device: auto
output_dir: runs/line_path_gpu
