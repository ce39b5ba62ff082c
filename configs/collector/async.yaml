# collector=async: a MultiAsyncCollector worker collects the next batch while this process updates
defaults:
  - sync
  - _self_

mode: async
