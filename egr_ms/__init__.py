"""egr-ms: Evidence-Gated Regularization reproduced in ManiSkill3/SAPIEN."""
