# VAE on MNIST from a local folder (nothing is downloaded): put the four unzipped files
# train-images-idx3-ubyte, train-labels-idx1-ubyte, t10k-images-idx3-ubyte and
# t10k-labels-idx1-ubyte into <data.root>/MNIST/raw/, then
# python scripts/train.py --config configs/vae_mnist.yaml --set data.root=/path/to/folder
# For Fashion-MNIST: --set data.name=fashion_mnist (files under <root>/FashionMNIST/raw/).
model:
  name: vae
  latent_dim: 16
  hidden: [512, 256]
  likelihood: bernoulli
  iwae_k: 100
data:
  name: mnist
  root: data
  binarize: true
train:
  steps: 20000
  batch_size: 128
  lr: 1.0e-3
  seed: 0
  eval_every: 1000
  eval_size: 2000
  checkpoint_every: 2000
out_dir: runs/vae_mnist
