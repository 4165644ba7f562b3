"""
ContrastiveTD3 whose actor loss trains the encoder too: the ``critic+contrastive+actor`` and ``critic+actor`` routes of
the paper's Figure 6, rows ``routing-critic+contrastive+actor`` and ``routing-critic+actor`` of docs/ablations.md
("Gradient routing"), which scored 0.00 and 0.01 on point_mass. With ``actor_trains_encoder=False``,
:class:`ActorRoutedTD3` trains exactly as :class:`~sb3_pixgoal.ContrastiveTD3`.
"""

from typing import Any

import torch as th

from sb3_pixgoal import ContrastiveTD3


class ActorRoutedTD3(ContrastiveTD3):
    """
    :class:`~sb3_pixgoal.ContrastiveTD3` with the actor loss routed into the encoder.

    :param args: ContrastiveTD3's positional arguments.
    :param actor_trains_encoder: The actor acts on a fresh encoder pass, and its loss steps the encoder too.
    :param kwargs: ContrastiveTD3's keyword arguments (``encoder_gradients`` picks the other routes).
    """

    def __init__(self, *args: Any, actor_trains_encoder: bool = False, **kwargs: Any) -> None:
        self.actor_trains_encoder = actor_trains_encoder
        super().__init__(*args, **kwargs)

    def _actor_features(self, images: th.Tensor, features: th.Tensor) -> th.Tensor:
        if not self.actor_trains_encoder:
            return super()._actor_features(images, features)
        # The encoder just stepped in place, so the actor needs a fresh pass to backpropagate into it.
        encoder = self.policy.encoder
        return encoder.merge_latents(encoder.pixel_encoder(encoder.translate(images, encoder.augmentation_pad)))

    def _actor_optimizers(self) -> list[th.optim.Optimizer]:
        optimizers = super()._actor_optimizers()
        return [*optimizers, self.policy.encoder.optimizer] if self.actor_trains_encoder else optimizers
