# AT-Net Att12 (Table I): attention on L1 and L2 only.
run:
  name: att12               # run directory name
embedding:
  levels: [1, 2]            # attended levels
