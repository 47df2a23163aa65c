# GPU recipe: online extraction on the GPU, AMP and gradient checkpointing.
#   One GPU:  lightgluestick train fit --recipe gpu
#   Several:  torchrun --nproc_per_node=G -m lightgluestick.cli train fit --recipe gpu   (batch is global)
# Online extraction runs the front-end image by image in the main process (OpenCV LSD is CPU-only), so
# it bounds the step time; for short GPU sessions export a cache first and train from it:
#   lightgluestick train export --recipe gpu   then   lightgluestick train fit --recipe gpu online=false
# For a lease of a few minutes, the line path from the line_path_640 caches is the prepared command:
#   lightgluestick train sitting --recipe line_path_gpu --seconds 480 --out candidate.pth   (line_path_gpu.yaml)
train_images: ../shared/data/line_images/train.txt
val_images: ../shared/data/line_images/val.txt
online: true
train_cache: runs/cache/line_images_train_gpu.h5
val_cache: runs/cache/line_images_val_gpu.h5
n_train_pairs: 7070         # ten pairs per training image per epoch
n_val_pairs: 154
resample_each_epoch: true
data_seed: 0
patch_shape: [640, 480]
augment: true
features: aliked
lines: opencv
max_keypoints: 512
max_lines: 250
merge_radius: 4.0
init: aliked-lightglue
checkpointed: true          # reference: gradient checkpointing of every layer
batch_size: 32              # paper: 32 on one A100
epochs: 40                  # reference homography stage: 40 epochs, decay from epoch 20
lr: 1.0e-4
lr_schedule: exp
lr_unit: epoch
lr_decay_start: 20
lr_exp_div_10: 10
clip_grad: null
amp: true
amp_dtype: float16
num_workers: 6
log_every: 20
val_every: 500
save_every: 500
output_dir: runs/gpu
device: auto
