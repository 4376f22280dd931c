# The thesis's CNMP (§7.1): encoder and query networks of 2 hidden layers, 128 wide.
hidden: 128
encoder_layers: 2
query_layers: 2
latent: 128
sigma_min: 0.001      # floor on the predicted sigma (the original has none and fails with NaN)
sigma_lw: null        # set e.g. 0.1 for locally weighted aggregation (§7.6); null is the plain mean
conv_channels: [8, 16, 32, 64]   # convolutional encoder for image channels (§7.2)
image_features: 32
