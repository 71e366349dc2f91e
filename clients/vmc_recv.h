/* retarget-sub --vmc: a VMC Marionette that records (vmc_recv.c). */
#ifndef VMC_RECV_H
#define VMC_RECV_H

/* Listen on listen (ADDR:PORT) until count bundles (count < 0: no limit),
 * timeout seconds without one (timeout <= 0: none) or SIGINT / SIGTERM;
 * jsonl and record (NULL: not written) as retarget-sub's. Returns the exit
 * status. */
int vmc_sub_run(const char *listen, const char *jsonl, const char *record, long count,
                double timeout, int quiet);

#endif
