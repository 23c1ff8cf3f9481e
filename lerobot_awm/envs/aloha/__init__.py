"""ALOHA bimanual suite (the humanoid stand-in): gym-aloha's transfer-cube and insertion scenes."""
