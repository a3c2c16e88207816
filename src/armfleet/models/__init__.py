"""Models: the 938-parameter trajectory decoder, the trajectory VAE, MLPs, trajectory normalisation."""

from armfleet.models.decoder import ALPHA_DIM, N_PARAMS, decode, init_decoder, trajectory_loss
from armfleet.models.mlp import gaussian_kl, init_mlp, mlp
from armfleet.models.normalize import denormalize, normalize
from armfleet.models.vae import VAEConfig, encode, init_vae, train_vae, vae_loss

__all__ = ["ALPHA_DIM", "N_PARAMS", "VAEConfig", "decode", "denormalize", "encode", "gaussian_kl", "init_decoder",
           "init_mlp", "init_vae", "mlp", "normalize", "train_vae", "trajectory_loss",
           "vae_loss"]
