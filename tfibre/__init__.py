"""tfibre: a dense sphere settling through a suspension of rigid slender fibres in Stokes flow."""

__version__ = "0.1.0"
