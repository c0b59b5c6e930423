"""Small networks: an MLP (``mlp``), time embeddings, an MLP with time embedding
(``time_mlp``) and a small UNet (``unet``). Import the module you need."""
