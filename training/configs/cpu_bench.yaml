# CPU benchmark recipe (benchmarks/segment.py): ResNet-18-FPN from scratch on
# `synth --mode photos --statues 50 --views 4 --size 320x240` (160 training photos,
# 12 epochs = 960 iterations). Measured on the idle 2-core machine: 18.7 min, segm AP50
# 0.432 (README "Segmentation / Measured"). Changes from the first recipe (0.391 in
# 800 iterations at 192 px): anchors from 8 px (hands and faces are 8-10 px boxes),
# the native 240 px working size, 2 threads, and a box head that also sees a 4x window
# around each box (face AP50 0.23 -> 0.33).
backbone: resnet18
weights: none
norm: gn
trainable_layers: 5
fpn_channels: 64
box_head_dim: 256
mask_head_channels: [64, 64]
anchor_sizes: [8, 16, 32, 64, 128]
box_context: 4.0
image_size: 240
rpn_pre_nms_top_n_train: 600
rpn_post_nms_top_n_train: 300
rpn_pre_nms_top_n_test: 300
rpn_post_nms_top_n_test: 150
rpn_batch_size_per_image: 128
box_batch_size_per_image: 128
box_detections_per_img: 50
optimizer: adamw
lr: 0.001
weight_decay: 0.0001
warmup_iters: 50
schedule: cosine
epochs: 12
batch_size: 2
clip_grad: 10.0
hflip: 0.5
scale_jitter: null  # off in the best measured CPU run
color_jitter: 0.1
eval_every: 4
device: cpu
threads: 2
seed: 0
