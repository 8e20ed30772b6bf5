# A batch of the messages one composed loop process published on the loop topics, sent
# every ~20 ms (msbs_graph.trace): what the recorder and the runner's monitor read in
# place of each loop topic at 2 kHz. Entry i is message i of the batch: its topic
# topics[topic_index[i]], its publish time stamp_ns[i] and its CDR bytes
# payload[end[i-1]:end[i]] (end[-1] = 0), exactly as published on the topic itself.
string source            # the publishing process (host:pid); sequence counts per source
uint64 sequence          # the source's batch number, from 0: a gap is a lost batch
bool final               # the source's last batch (its process is closing)
string[] topics          # the topics the source carries, by index
string[] types           # their message types (pkg/msg/Name), by index
uint64[] totals          # by index: messages published on the topic up to this batch's end
uint8[] topic_index      # per entry: the index of its topic
int64[] stamp_ns         # per entry: when it was published (system clock) [ns]
uint32[] end             # per entry: the end offset of its CDR bytes in payload
uint8[] payload          # the entries' CDR bytes, back to back
