"""Networks: PointNet, the DCP-style cross-attention, observation encoders, heads, U-Net."""
