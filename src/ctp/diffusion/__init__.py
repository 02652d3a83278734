"""The EDM diffusion teacher D_phi: preconditioning, loss and the Heun probability-flow solver."""
