"""Score-based generative models (Song & Ermon 2019, 2020; Song et al. 2021)."""
