# The inference-conditions sampler (2-8x zooms, +-180 deg rotations) at a quarter of
# cpu_inference's cost per pair, so that the export, two variants side by side, their calibration and
# the suite fit in a few hours of a CPU: 640x480 patches (the reference's, docs/reference.md §1.1) and
# keypoint budgets drawn per batch in 512..1024 (cpu_inference: 1024x768, 512..2048). Trained at the
# reference's training merge radius 4 (§1.3); the reference's demo runs the weights at 3 (§5.1), and so
# does `train calibrate` (meta.frontend), whose file is what the suite judges.
#   lightgluestick train export --recipe cpu_inference_640 --workers 2
#   lightgluestick train fit --recipe variant_frozen_640 --resume auto    # and variant_distill_640
base: cpu_inference
train_cache: runs/cache/line_images_train_inference_640.h5
val_cache: runs/cache/line_images_val_inference_640.h5
n_train_pairs: 600                # 150 steps per epoch at batch 4
patch_shape: [640, 480]
max_keypoints: 1024
max_keypoints_range: [512, 1024]
epochs: 2
max_steps: 200
lr_decay_start: 120               # flat 1e-4 to step 120, then /10 every 80: 1e-5 at step 200
lr_exp_div_10: 80
val_every: 0                      # calibration on the val cache replaces it
save_every: 25
output_dir: runs/cpu_inference_640
