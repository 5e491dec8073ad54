# @package _global_
# The paper's learner, as the recipe's defaults train it (one-step targets, plain critics with
# target networks, learning rate 3e-4, the entropy target -dim(A), 100,000 env steps): the
# configuration of every committed grid. This preset sets nothing; it names the defaults so
# that `make run PRESET=paper` trains them.
#
#   python recipes/bsac_freefloating.py +preset=paper                      # = python recipes/bsac_freefloating.py
