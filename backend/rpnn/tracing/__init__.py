"""Tracing: free-flight sampling and transmittance in media, the path integrator, the
in-scattered radiance estimator. One implementation shared by reference renders,
training data and the RPNN renderer."""
