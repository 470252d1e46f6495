# AT-Net Att23 (Table I): attention on L2 and L3 only.
run:
  name: att23               # run directory name
embedding:
  levels: [2, 3]            # attended levels
