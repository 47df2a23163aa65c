# Low-lr variant: LightGlue's own layers at a tenth of the lr, the rest (ALMP, line and confidence heads)
# at lr.
#   lightgluestick train fit --recipe variant_lowlr        # --resume auto: starts, or continues after an interruption
base: cpu_inference
lr_scaling: [[0.1, ["@lightglue"]]]
output_dir: runs/variant_lowlr
