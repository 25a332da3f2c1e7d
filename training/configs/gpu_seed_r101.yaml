# GPU recipe closest to the seed paper (ResNet-101-FPN, all layers fine-tuned).
# torchvision publishes COCO Mask R-CNN weights only for ResNet-50, so this recipe
# starts the ResNet-101 backbone from ImageNet weights (downloaded once by torchvision)
# and the FPN/heads from scratch; see gpu_coco_r50.yaml for the COCO-initialised variant.
backbone: resnet101
weights: imagenet
norm: frozen_bn
trainable_layers: 5
image_size: 800
max_size: 1333
optimizer: sgd
lr: 0.01
momentum: 0.9
weight_decay: 0.0001
warmup_iters: 200
schedule: step
lr_steps: [70, 90]
epochs: 100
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
