# configs/citrus/apple-synth.yaml with pale leaves in the synthetic orchard: applebbch81 and the
# same 800 whole-box v2 crops (the same fruit and labels, file for file) but a quarter of the
# leaf clusters pale yellow-green, one class, no orange photo. Made by
#   dataset synth --generator v2 --out datasets/synth-v2-pale --crops 800 --seed 0 --boxes whole --options configs/citrus/synth-pale-leaves.json
path: ../..
train: [../shared/datasets/applebbch81/train.txt, datasets/synth-v2-pale/train.txt]
val: [../shared/datasets/applebbch81/val.txt, datasets/synth-v2-pale/val.txt]
names:
  0: orange
