from sb3_pixgoal.contrastive_td3.contrastive_td3 import ContrastiveTD3
from sb3_pixgoal.contrastive_td3.policies import CnnPolicy, ContrastiveTD3Policy, MultiInputPolicy

__all__ = ["CnnPolicy", "ContrastiveTD3", "ContrastiveTD3Policy", "MultiInputPolicy"]
