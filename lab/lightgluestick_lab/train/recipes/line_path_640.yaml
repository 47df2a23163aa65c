# The line path of the last layers trained on cached trunk states (docs/training.md, "The line path of the last layers"):
# LightGlue's attention and point heads frozen, the ALMP layers before the trained ones left at their
# zero initialisation, so the node states entering the trained layers are a fixed function of a pair and
# are exported once (`train export-trunk`, one trunk forward per pair). Same sampler and front-end as
# cpu_inference_640 over twice its distinct pairs; `trunk_pairs` of them get trunk states (finished parts
# are kept when it grows).
#   lightgluestick train export --recipe line_path_640 --workers 2
#   lightgluestick train export-trunk --recipe line_path_640
#   lightgluestick train fit --recipe line_path_640 --resume auto
base: cpu_inference_640
train_cache: runs/cache/line_images_train_inference_640_1200.h5
n_train_pairs: 1200
output_dir: runs/line_path_640
trunk_cache: runs/cache/line_images_train_inference_640_1200_trunk
trunk_splits: [1, 3]
trunk_pairs: 1200
line_path_layers: 3
val_every: 0
save_every: 50
log_every: 10
num_threads: 1
