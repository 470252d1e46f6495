# AT-Net (Resnet) ablation (Table III): a ResNet-18 backbone (to layer2) instead of Inception-v3.
run:
  name: resnet              # run directory name
embedding:
  backbone: resnet18        # pretrained weights: embedding.pretrained=/path/to/resnet18.pth
