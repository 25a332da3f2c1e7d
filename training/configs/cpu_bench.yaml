# CPU benchmark recipe (benchmarks/segment.py): the cpu_demo model trained longer,
# from scratch, on `synth --mode photos --statues 50 --views 4 --size 320x240`
# (160 training images, 10 epochs = 800 iterations). threads 1: the cores are shared.
backbone: resnet18
weights: none
norm: gn
trainable_layers: 5
fpn_channels: 64
box_head_dim: 256
mask_head_channels: [64, 64]
anchor_sizes: [16, 32, 64, 128, 256]
image_size: 192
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
epochs: 10
batch_size: 2
clip_grad: 10.0
hflip: 0.5
scale_jitter: null  # off in the best measured CPU run (docs/segment.md)
color_jitter: 0.1
eval_every: 5
device: cpu
threads: 1
seed: 0
