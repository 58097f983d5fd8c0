"""The paper's scheme in numpy: plant (1), filter (6), RBF networks, observer (10)/(44), backstepping (30)/(51),
evaluation (40), the design conditions and the offline sampled-data simulation."""
