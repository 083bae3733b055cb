"""Encoder, decoder, the parametric deformation space (reference set, Eq. 5 fitting, DR PCA), losses."""
