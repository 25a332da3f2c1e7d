# GPU recipe: ResNet-50-FPN Mask R-CNN from torchvision's COCO weights (box and mask
# predictors re-initialised for our labels), all layers fine-tuned, as the seed paper
# does from MS-COCO. Needs internet once to fetch the weights.
backbone: resnet50
weights: coco
norm: frozen_bn
trainable_layers: 5
image_size: 800
max_size: 1333
optimizer: sgd
lr: 0.005
momentum: 0.9
weight_decay: 0.0001
warmup_iters: 100
schedule: step
lr_steps: [35, 45]
epochs: 50
batch_size: 4
amp: true
clip_grad: 10.0
hflip: 0.5
scale_jitter: [0.75, 1.25]
color_jitter: 0.3
eval_every: 5
keep_checkpoints: 2
device: cuda
workers: 4
seed: 0
