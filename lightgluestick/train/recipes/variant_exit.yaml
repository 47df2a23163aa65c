# #12 item 1: only the early-exit / pruning classifiers (token_confidence) train; every other weight stays
# the initialisation's (LightGlue-ALIKED on endpoints, the package default). At full depth the matches,
# scores and line matches are therefore exactly the default's; what changes is when the matcher may stop
# or prune. LightGlue's classifiers were fitted on keypoint-only graphs; these see the keypoint + junction
# graphs, budgets and warps of cpu_inference. The heads are one linear layer each on detached features,
# so the lr is 10x and a step costs a forward pass (no backward through the network).
#   lightgluestick train fit --recipe variant_exit --resume auto
base: cpu_inference
lr_scaling: [[10, ["^token_confidence\\."]], [0, ["."]]]
max_steps: 150
val_every: 0                      # the validation loss is the final layer's, which this run cannot change
output_dir: runs/variant_exit
