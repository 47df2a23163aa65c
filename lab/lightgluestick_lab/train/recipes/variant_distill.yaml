# Distillation variant: every layer trains at lr, plus KL(teacher || student) of the keypoints' assignment
# rows and columns, every layer, against the frozen initialisation run without lines.
#   lightgluestick train fit --recipe variant_distill        # --resume auto: starts, or continues after an interruption
base: cpu_inference
distill_weight: 1.0
output_dir: runs/variant_distill
