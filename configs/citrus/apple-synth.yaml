# Pretraining data for citrus: applebbch81 (real orchard apples) and the whole-box synthetic
# orchard v2 crops, one class. No orange photo is in it. The synthetic crops are made by
#   dataset synth --generator v2 --out datasets/synth-v2-whole --crops 800 --seed 0 --boxes whole
path: ../..
train: [../shared/datasets/applebbch81/train.txt, datasets/synth-v2-whole/train.txt]
val: [../shared/datasets/applebbch81/val.txt, datasets/synth-v2-whole/val.txt]
names:
  0: orange
