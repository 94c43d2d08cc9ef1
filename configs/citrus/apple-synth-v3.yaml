# Pretraining data for citrus: applebbch81 (real orchard apples) and the synthetic orchard v3
# crops (v2's whole-box crops, same fruit and labels, with windfalls, backlight and glare),
# one class. No orange photo is in it. The synthetic crops are made by
#   dataset synth --generator v3 --out datasets/synth-v3 --crops 800 --seed 0
path: ../..
train: [../shared/datasets/applebbch81/train.txt, datasets/synth-v3/train.txt]
val: [../shared/datasets/applebbch81/val.txt, datasets/synth-v3/val.txt]
names:
  0: orange
