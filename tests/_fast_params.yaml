gate:
  max_epochs: 2
behaviour:
  max_epochs: 2
