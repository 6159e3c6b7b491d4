"""Virtual cart-pole driven by the PS Move controller's pitch angular velocity."""
