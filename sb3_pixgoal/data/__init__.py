"""Offline data and what is made from it: datasets of rendered episodes, contrastive pretraining of the encoder on
them, and diverse goal subsets chosen by the encoder."""
