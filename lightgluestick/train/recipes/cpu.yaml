# CPU recipe: a 2-core, ~2-hour run from cached features (sized from measured step/export times,
# see the numbers in the comments). Export first:  lightgluestick train export --recipe cpu
# then train:                                      lightgluestick train fit --recipe cpu
train_images: ../shared/data/line_images/train.txt
val_images: ../shared/data/line_images/val.txt
train_cache: runs/cache/line_images_train.h5
val_cache: runs/cache/line_images_val.h5
n_train_pairs: 1000
n_val_pairs: 154            # two pairs per validation image
data_seed: 0
patch_shape: [640, 480]     # reference §1.1
augment: true
features: aliked
lines: opencv
max_keypoints: 512          # reference §1.3, homography stage
max_lines: 250
merge_radius: 4.0
init: lightgluestick-aliked # LightGlue-ALIKED converted: "LightGlue on endpoints"
checkpointed: false
batch_size: 4
epochs: 4
lr: 1.0e-4
lr_schedule: exp
lr_unit: epoch              # decay from epoch 2, 100x lower at the last epoch (§1.2 rule, scaled)
clip_grad: null
amp: false
num_threads: 2
num_workers: 0
log_every: 10
val_every: 250
save_every: 50
output_dir: runs/cpu
device: cpu
