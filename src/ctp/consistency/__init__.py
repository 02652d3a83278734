"""The Consistency Trajectory Model student G_theta: preconditioning, losses, sampler, discriminator."""
