# configs/citrus/apple-synth.yaml with twice the synthetic orchard: applebbch81 and 1600
# whole-box synthetic v2 crops (1440 train, 160 val), one class, no orange photo. Made by
#   dataset synth --generator v2 --out datasets/synth-v2-whole-1600 --crops 1600 --seed 0 --boxes whole
# (the same seed: its first 800 crops' labels are synth-v2-whole's).
path: ../..
train: [../shared/datasets/applebbch81/train.txt, datasets/synth-v2-whole-1600/train.txt]
val: [../shared/datasets/applebbch81/val.txt, datasets/synth-v2-whole-1600/val.txt]
names:
  0: orange
