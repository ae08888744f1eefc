"""datagen: training-data synthesis for latent 3D character posing models."""

__version__ = "0.1.0"
