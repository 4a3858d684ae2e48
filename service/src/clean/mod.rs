//! Robust variational-Bayesian CP factorisation.
