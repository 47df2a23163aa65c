# The distillation variant on the cheaper cpu_inference_640 cache: every layer at lr, plus the keypoints' KL term.
#   lightgluestick train fit --recipe variant_distill_640 --resume auto
base: cpu_inference_640
distill_weight: 1.0
output_dir: runs/variant_distill_640
