/* probe PORT [TIMEOUT_MS]: send a padded Subscribe to 127.0.0.1:PORT and
 * wait for the daemon's Cookie. Exit 0 if one came within TIMEOUT_MS
 * (default 1000), 1 otherwise. The system tests use it to ask "does the
 * daemon answer on this port?". */
#include <arpa/inet.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "rt_wire.h"

int main(int argc, char **argv)
{
	if (argc < 2) {
		fprintf(stderr, "usage: probe PORT [TIMEOUT_MS]\n");
		return 2;
	}
	int port = atoi(argv[1]), timeout = argc > 2 ? atoi(argv[2]) : 1000;
	int s = socket(AF_INET, SOCK_DGRAM, 0);
	struct sockaddr_in da = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port),
				 .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
	if (s < 0 || connect(s, (struct sockaddr *)&da, sizeof da))
		return 1;
	Retargetd__V1__Subscribe sb = RETARGETD__V1__SUBSCRIBE__INIT;
	sb.client_version = 1;
	static const uint8_t pad[64];
	sb.padding.data = (uint8_t *)pad;
	sb.padding.len = 58;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_SUBSCRIBE;
	p.subscribe = &sb;
	uint8_t b[256];
	size_t len = rtw_encode(&p, b, sizeof b);
	if (send(s, b, len, 0) < 0)
		return 1; /* ECONNREFUSED from an earlier ICMP: nobody there */
	struct pollfd pf = {.fd = s, .events = POLLIN};
	if (poll(&pf, 1, timeout) <= 0)
		return 1;
	uint8_t r[2048];
	ssize_t n = recv(s, r, sizeof r, 0);
	if (n <= 0)
		return 1;
	static rtw_arena arena;
	rtw_packet *q;
	if (rtw_decode(&arena, r, (size_t)n, &q) != RTW_OK ||
	    q->body_case != RETARGETD__V1__PACKET__BODY_COOKIE)
		return 1;
	printf("cookie from 127.0.0.1:%d\n", port);
	return 0;
}
