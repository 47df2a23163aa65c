# The frozen variant on the cheaper cpu_inference_640 cache: LightGlue's own layers frozen.
#   lightgluestick train fit --recipe variant_frozen_640 --resume auto
base: cpu_inference_640
lr_scaling: [[0, ["@lightglue"]]]
output_dir: runs/variant_frozen_640
