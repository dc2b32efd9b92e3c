# Broken on purpose: line 5, an explicit tag (!!python/object) is refused; recipes hold plain
# data only.
# expect: line=5 path= message=tags \(tag:yaml.org,2002:python/object:os.system\) are refused
recipe: python-tag
description: !!python/object:os.system {}
steps:
  - dwell: 1
