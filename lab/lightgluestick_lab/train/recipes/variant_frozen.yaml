# Frozen variant: LightGlue's own layers frozen (lr factor 0: attention, input projection, positional
# encoding, point head); only ALMP, the line head and the confidence heads train. With max_lines=0 the
# model equals LightGlue-ALIKED exactly (tests/train/test_loop.py).
#   lightgluestick train fit --recipe variant_frozen        # --resume auto: starts, or continues after an interruption
base: cpu_inference
lr_scaling: [[0, ["@lightglue"]]]
output_dir: runs/variant_frozen
