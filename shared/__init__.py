"""Code shared by every obik service: conventions and geometry, the wire vocabulary, the bus."""
