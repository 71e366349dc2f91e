/* retargetd: the table of publishers (rd_output.h), opened in this order,
 * and what the streams call to reach every one of them. A new publisher:
 * its file (its rd_output_ops) and a line in the table. */
#include "rd_output.h"

#include <stddef.h>

#include "rd_host.h"
#include "rt_solver.h" /* rt_now_ns */

extern const rd_output_ops rd_output_udp; /* rd_out_udp.c: the UDP protocol's subscribers */
extern const rd_output_ops rd_output_vmc; /* rd_out_vmc.c: VMC (OSC) to Marionettes */

const rd_output_ops *const rd_outputs[] = {
    &rd_output_udp,
    &rd_output_vmc,
    NULL,
};

void rd_outputs_stream_changed(rd_daemon *d, struct rd_stream *s)
{
	for (int i = 0; i < d->noutputs; i++)
		d->out[i].ops->stream_changed(d->out[i].self, s);
}

int rd_outputs_publish(rd_daemon *d, struct rd_stream *s, uint64_t seq, int64_t capture_ns,
                       int64_t rx_ns)
{
	int n = 0;
	for (int i = 0; i < d->noutputs; i++) {
		rd_output_inst *o = &d->out[i];
		int64_t t0 = rt_now_ns();
		n += o->ops->publish(o->self, s, seq, capture_ns, rx_ns);
		rd_hist_add(&o->publish_hist, (double)(rt_now_ns() - t0) * 0.01);
		o->publishes++;
	}
	return n;
}

int rd_outputs_receivers(rd_daemon *d, const struct rd_stream *s)
{
	int n = 0;
	for (int i = 0; i < d->noutputs; i++)
		if (d->out[i].ops->receivers)
			n += d->out[i].ops->receivers(d->out[i].self, s);
	return n;
}
