/* libFuzzer target: libretarget-client's datagram handling (clients/rtc.c
 * sub_handle: cookies, errors, target skeletons and poses reassembled per
 * stream), without a socket. rtc.c is compiled into this target so its
 * static handler can be called; the subscriber's socket is -1, so what it
 * would send fails quietly.
 *
 * Input: datagrams, each preceded by a 2-byte little-endian length, as for
 * fuzz_wire. Invariants: every event the handler reports is well formed
 * (a pose's joints match its target skeleton's, a target skeleton of 1 to
 * RTC_MAX_JOINTS joints); ASan / UBSan do the rest.
 */
#include "../../clients/rtc.c"

static void die(const char *what)
{
	fprintf(stderr, "fuzz_client: invariant broken: %s\n", what);
	abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	rtc_subscriber *s = calloc(1, sizeof *s);
	if (!s)
		return 0;
	s->fd = -1;
	s->content = RTC_CONTENT_ROTATIONS | RTC_CONTENT_POSITIONS;
	while (size >= 2) {
		size_t n = (size_t)data[0] | (size_t)data[1] << 8;
		data += 2;
		size -= 2;
		if (n > size)
			n = size;
		if (n > RTW_MAX_DATAGRAM)
			n = RTW_MAX_DATAGRAM;
		memcpy(s->buf, data, n);
		rtc_event ev;
		rtc_err err;
		memset(&ev, 0, sizeof ev);
		if (sub_handle(s, n, &ev, &err) == 1) {
			if (ev.type == RTC_EV_POSE) {
				const rtc_pose *p = ev.pose;
				if (!p || p->njoints < 1 || p->njoints > RTC_MAX_JOINTS)
					die("pose joints");
				if (p->target && p->target->njoints != p->njoints)
					die("pose and its target skeleton disagree");
			} else if (ev.type == RTC_EV_TARGET) {
				if (!ev.target || ev.target->njoints < 1 ||
				    ev.target->njoints > RTC_MAX_JOINTS)
					die("target joints");
			}
		}
		data += n;
		size -= n;
	}
	rtc_subscriber_close(s);
	return 0;
}
