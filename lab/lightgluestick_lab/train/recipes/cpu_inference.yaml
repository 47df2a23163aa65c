# The CPU recipe at inference conditions. Keypoint budgets drawn per batch up to 2048 (the
# Pipeline's default; glue-factory trains LightGlue at 2048), larger patches, and a sampler that adds
# large zooms (2-8x, either direction) and in-plane rotations (+-180 deg) to the reference's warps.
# line_images are stored at <= 640 px (longest side), so 1024x768 patches upsample the source ~1.6x.
# A new cache is needed (other keypoint count, patch size and sampler):
#   lightgluestick train export --recipe cpu_inference --workers 2
#   lightgluestick train fit --recipe cpu_inference     # --resume auto: starts, or continues after an interruption
# 600 steps of batch 4 (up to 2048 keypoints + 250 lines per view) take hours on a CPU: --resume auto spreads
# them over several runs (step costs: docs/results.md, "Training costs"). On Linux start it with
# MALLOC_MMAP_THRESHOLD_=1048576, so that glibc returns the freed buffers of the varying batch sizes.
base: cpu
train_cache: runs/cache/line_images_train_inference.h5
val_cache: runs/cache/line_images_val_inference.h5
patch_shape: [1024, 768]
max_keypoints: 2048               # what the cache (and validation) keeps per view: the largest budget
max_keypoints_range: [512, 2048]  # one budget per training batch, uniform
homography_mix: {perspective: 0.5, zoom: 0.25, rotation: 0.25}
zoom_range: [2.0, 8.0]
max_rotation: 180.0
epochs: 3                         # 1000 pairs / batch 4 = 250 steps per epoch; max_steps cuts at 600
max_steps: 600
lr_decay_start: 300               # steps (lr_unit: step): flat to 300, then /10 every 150: 1e-6 at step 600
lr_exp_div_10: 150
output_dir: runs/cpu_inference
