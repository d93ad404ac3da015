# The paper's formation law (Hafez et al., eq. (20), generalized to keep the mean rate
# for any N): consensus with the two neighbours, gamma = control.formation_gain.
# Every other setting is the built-in default, i.e. configs/control.yaml (a test keeps
# the two files equal but for the law).  The paper's scenarios (scenarios/case1-paper.yaml,
# scenarios/case2-paper.yaml) fly it, to reproduce the paper's figures.
control:
  formation_law: ring
