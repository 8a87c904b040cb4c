# fleetd's HTTP API. A test (services/fleetd/tests/api/openapi.rs) fails when this file and the router disagree.
openapi: 3.1.0
info:
  title: fleetd
  version: 0.1.0
  license:
    name: Apache-2.0
    identifier: Apache-2.0
  description: 'The sustain fleet back-end. Authenticate with `Authorization: Bearer <token>` (operators get one from `fleetd
    token create --role operator`; `POST /v1/riders` and `POST /v1/bikes` answer with the new rider''s or bike''s token).
    SI units, SoC as a fraction 0..1, RFC 3339 UTC times, durations in seconds.


    Every error is `application/problem+json` with a machine-readable `code` (see the `Problem` schema for
    every code and what it means):


    | status | meaning |

    | --- | --- |

    | 400 | Malformed: not JSON, wrong types, missing or unknown fields, unparsable query |

    | 401 | Missing, unknown, expired or revoked token |

    | 403 | This role may not do this (or a bike acting for another bike) |

    | 404 | No such resource (or another rider''s) |

    | 409 | Conflicts with the current state (open rental, closed rental, different lock report) |

    | 410 | The reservation expired |

    | 413 | Body larger than MAX_BODY_BYTES |

    | 415 | Body not sent as application/json |

    | 422 | Well-formed but invalid values (NaN/Infinity-free ranges, SoC outside 0..1, negative durations, wrong ψ version)
    |

    | 503 | Database unreachable (readiness) or request timed out |


    A rejected request changes no state.'
servers:
- url: http://127.0.0.1:8080
tags:
- name: operations
- name: auth
- name: riders
- name: bikes
- name: rentals
- name: fleet
- name: gbfs
- name: plans
paths:
  /healthz:
    get:
      summary: Liveness
      description: 'Roles: public.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Status'
      security: []
      tags:
      - operations
  /readyz:
    get:
      summary: 'Readiness: the database answers'
      description: 'Roles: public.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Status'
        '503':
          $ref: '#/components/responses/P503'
      security: []
      tags:
      - operations
  /metrics:
    get:
      summary: Prometheus metrics (text format 0.0.4)
      description: 'Request counters of this process, and fleet gauges read from the database at most once per write
        through this process or GBFS_CACHE_S. 503 when the database does not answer.


        Roles: public.'
      responses:
        '200':
          description: OK
          content:
            text/plain:
              schema:
                type: string
        '503':
          $ref: '#/components/responses/P503'
      security: []
      tags:
      - operations
  /v1/clock:
    get:
      summary: The clock fleetd runs on
      description: 'Roles: public.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Clock'
      security: []
      tags:
      - operations
    put:
      summary: Move the manual clock (CLOCK=manual only)
      description: 'Give `now` (not before the current time) or `advance_s`. The new reading is saved in the database before
        the answer, and a restarted fleetd with CLOCK=manual resumes at the later of the saved reading and CLOCK_START, so
        simulated time never goes back across restarts. Runs the expiry / lost-contact sweep at the new time before answering.
        409 when fleetd runs on the system clock; 422 for a move back in time or past 9999-12-31T23:59:59.999Z (the last
        instant RFC 3339 can write), which leaves the clock where it was. A 503 (the database did not take the new
        reading) also leaves it where it was, so retrying an `advance_s` moves the clock once; a reply lost in transit
        cannot be told from one never sent, so a client that must not move twice sends `now`, which is idempotent.


        Roles: operator.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Clock'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '409':
          $ref: '#/components/responses/P409'
        '413':
          $ref: '#/components/responses/P413'
        '415':
          $ref: '#/components/responses/P415'
        '422':
          $ref: '#/components/responses/P422'
        '503':
          $ref: '#/components/responses/P503'
      security:
      - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/SetClock'
      tags:
      - operations
  /v1/tokens:
    post:
      summary: Issue a token (printed once; only its hash is stored)
      description: 'Roles: operator. 409: the bike or rider named is retired. With an Idempotency-Key, a retry
        with the same key and body (an answer lost in transit) answers 200 with a fresh token of the same role
        and subject, and revokes the token the lost answer carried, so one live token results.'
      responses:
        '200':
          description: A fresh token for an earlier request with the same Idempotency-Key (whose token is revoked)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/IssuedToken'
        '201':
          description: Created
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/IssuedToken'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '409':
          $ref: '#/components/responses/P409'
        '413':
          $ref: '#/components/responses/P413'
        '415':
          $ref: '#/components/responses/P415'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/NewToken'
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          type: string
          minLength: 1
          maxLength: 128
          pattern: ^[!-~]{1,128}$
          description: 1 to 128 visible ASCII characters (no spaces); anything else is a 400.
        description: A retry with the same key and body returns a fresh token of the same role and subject (200)
          and revokes the earlier one; with a different body, 422.
      tags:
      - auth
  /v1/tokens/{id}:
    delete:
      summary: Revoke a token
      description: 'Roles: operator.'
      responses:
        '204':
          description: Revoked
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Token id (tok_…)
      tags:
      - auth
  /v1/riders:
    post:
      summary: Register a rider (answers with a rider token)
      description: 'The rider and its first token are one transaction: a failure registers neither. Retried with the
        same Idempotency-Key and body (an answer lost in transit), it answers 200 with the same rider and a fresh
        token, and revokes the token of the lost answer (only token hashes are stored, so that one cannot be sent
        again); with a different body under the key, 422; a rider retired since, 409. Without a key a repeated id is
        a 409.


        Roles: operator.'
      responses:
        '200':
          description: The rider an earlier request with the same Idempotency-Key registered, with a fresh token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RiderCreated'
        '201':
          description: Created
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RiderCreated'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '409':
          $ref: '#/components/responses/P409'
        '413':
          $ref: '#/components/responses/P413'
        '415':
          $ref: '#/components/responses/P415'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/NewRider'
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          type: string
          minLength: 1
          maxLength: 128
          pattern: ^[!-~]{1,128}$
          description: 1 to 128 visible ASCII characters (no spaces); anything else is a 400.
        description: A retry with the same key and body returns the same subject with a fresh token (200); with a
          different body, 422.
      tags:
      - riders
  /v1/riders/me/profile:
    get:
      summary: The caller's profile ψ
      description: 'Roles: rider.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Profile'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
      security:
      - bearer: []
      tags:
      - riders
  /v1/riders/me/rentals:
    get:
      summary: The caller's rentals with receipts, newest first
      description: 'Roles: rider.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RentalPage'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - &id001
        name: limit
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          maximum: 100
          default: 20
        description: Page size
      - &id002
        name: before
        in: query
        required: false
        schema: &id005
          type: string
          format: date-time
        description: Only rentals reserved before this time (the previous page's next_before)
      - &id_before_id
        name: before_id
        in: query
        required: false
        schema:
          type: string
        description: With before, also the rentals reserved at that very time whose id sorts before this one (the previous
          page's next_before_id); several rentals can share a time. 422 without before.
      tags:
      - riders
  /v1/riders/{id}:
    get:
      summary: A rider
      description: 'Roles: operator, or the rider themself (others: 404).'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rider'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
      security:
      - bearer: []
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Identifier
      tags:
      - riders
    delete:
      summary: Retire a rider (history stays)
      description: 'The rider''s tokens are revoked, and no new one is issued.


        Roles: operator.'
      responses:
        '204':
          description: Retired
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
      security:
      - bearer: []
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Identifier
      tags:
      - riders
  /v1/riders/{id}/profile:
    get:
      summary: A rider's profile ψ
      description: 'Roles: operator, or the rider themself (others: 404).'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Profile'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
      security:
      - bearer: []
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Identifier
      tags:
      - riders
  /v1/riders/{id}/rentals:
    get:
      summary: A rider's rentals with receipts
      description: 'Roles: operator, or the rider themself (others: 404).'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RentalPage'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Identifier
      - *id001
      - *id002
      - *id_before_id
      tags:
      - riders
  /v1/bikes:
    post:
      summary: Register a bike (answers with the bike's token)
      description: 'The bike and its first token are one transaction: a failure registers neither. Retried with the
        same Idempotency-Key and body (an answer lost in transit), it answers 200 with the same bike and a fresh
        token, and revokes the token of the lost answer (only token hashes are stored, so that one cannot be sent
        again); with a different body under the key, 422; a bike retired since, 409. Without a key a repeated id is
        a 409.


        Roles: operator.'
      responses:
        '200':
          description: The bike an earlier request with the same Idempotency-Key registered, with a fresh token
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BikeCreated'
        '201':
          description: Created
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BikeCreated'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '409':
          $ref: '#/components/responses/P409'
        '413':
          $ref: '#/components/responses/P413'
        '415':
          $ref: '#/components/responses/P415'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/NewBike'
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          type: string
          minLength: 1
          maxLength: 128
          pattern: ^[!-~]{1,128}$
          description: 1 to 128 visible ASCII characters (no spaces); anything else is a 400.
        description: A retry with the same key and body returns the same subject with a fresh token (200); with a
          different body, 422.
      tags:
      - bikes
    get:
      summary: Bikes, paginated by id, filterable by state and SoC
      description: 'Roles: operator.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BikePage'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - name: state
        in: query
        required: false
        schema:
          type: string
          enum:
          - available
          - reserved
          - in_use
          - disabled
          - lost_contact
          - retired
        description: "Derived state (lost_contact: its last ride ended without a lock report, by lost contact or force-closed after the ride started, and it has not reported since; not offered to riders)"
      - name: soc_min
        in: query
        required: false
        schema: &id003
          type: number
          minimum: 0
          maximum: 1
        description: Lowest SoC
      - name: soc_max
        in: query
        required: false
        schema: *id003
        description: Highest SoC
      - name: after
        in: query
        required: false
        schema:
          type: string
        description: 'Cursor: the previous page''s next_after'
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          maximum: 500
          default: 100
        description: Page size
      tags:
      - bikes
  /v1/bikes/nearby:
    get:
      summary: Free bikes near a position, ranked by distance and fleet need
      description: 'Score = walking distance − NEARBY_NEED_BONUS_M × fleet_need, lowest first: a bike that needs charge is
        recommended a little ahead of a nearer full one.


        Roles: rider, operator.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/NearbyList'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - name: lat
        in: query
        required: true
        schema:
          type: number
          minimum: -90
          maximum: 90
        description: Latitude (WGS84)
      - name: lon
        in: query
        required: true
        schema:
          type: number
          minimum: -180
          maximum: 180
        description: Longitude (WGS84)
      - name: radius_m
        in: query
        required: false
        schema:
          type: number
          minimum: 1
          maximum: 10000
          default: 1000
        description: Search radius, m
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          maximum: 100
          default: 20
        description: At most this many
      tags:
      - bikes
  /v1/bikes/{id}:
    get:
      summary: A bike with its SoC history
      description: 'Roles: operator, or the bike itself.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BikeDetail'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Identifier
      - name: history
        in: query
        required: false
        schema:
          type: integer
          minimum: 0
          maximum: 1000
          default: 100
        description: SoC samples to include
      tags:
      - bikes
    delete:
      summary: Retire a bike (revokes its tokens)
      description: 'Roles: operator.'
      responses:
        '204':
          description: Retired
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '409':
          $ref: '#/components/responses/P409'
      security:
      - bearer: []
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Identifier
      tags:
      - bikes
  /v1/bikes/{id}/commands:
    get:
      summary: Long poll for commands (the unlock with its set-point)
      description: 'Returns `{"commands": []}` when the wait ends with nothing to do. An unlock command stays pending until
        the bike acknowledges it with POST /v1/rentals/{id}/unlocked.


        Roles: the bike itself.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Commands'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Identifier
      - name: wait_s
        in: query
        required: false
        schema:
          type: number
          minimum: 0
          maximum: 25
        description: Longest wait, s (default LONG_POLL_MAX_S); answers at once when a command is pending
      tags:
      - bikes
  /v1/bikes/{id}/reports:
    post:
      summary: 'Idle report: SoC, position, fault'
      description: '409 while the bike is on a ride (its lock report ends the ride). A non-null `fault` disables the bike
        (GBFS is_disabled) until a report clears it.


        Roles: the bike itself.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Bike'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '409':
          $ref: '#/components/responses/P409'
        '413':
          $ref: '#/components/responses/P413'
        '415':
          $ref: '#/components/responses/P415'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/IdleReport'
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Identifier
      tags:
      - bikes
  /v1/reservations:
    post:
      summary: Reserve a bike; the answer carries the ride's set-point
      description: '409: the bike or the rider already has an open rental, or the bike is retired or faulty, or its last
        ride lost contact and it has not reported since. 404: unknown bike or rider. 422: invalid values, a route the
        planner cannot read or the fleet bike cannot ride in the expected time. 503 with Retry-After: a route with
        elevations must be planned and every planner permit (PLAN_CONCURRENCY, shared with /v1/plans) is in use.


        Roles: rider (for themself), operator (with rider_id).'
      responses:
        '200':
          description: The rental an earlier request with the same Idempotency-Key created
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rental'
        '201':
          description: Created
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rental'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '409':
          $ref: '#/components/responses/P409'
        '413':
          $ref: '#/components/responses/P413'
        '415':
          $ref: '#/components/responses/P415'
        '422':
          $ref: '#/components/responses/P422'
        '503':
          $ref: '#/components/responses/P503'
      security:
      - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/ReservationRequest'
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          type: string
          minLength: 1
          maxLength: 128
          pattern: ^[!-~]{1,128}$
          description: 1 to 128 visible ASCII characters (no spaces); anything else is a 400.
        description: A retry with the same key and body returns the first rental (200); with a different body, 422.
      tags:
      - rentals
  /v1/rentals/{id}:
    get:
      summary: A rental
      description: 'Roles: its rider (others: 404), its bike (others: 403), operator.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rental'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
      security:
      - bearer: []
      parameters: &id004
      - name: id
        in: path
        required: true
        schema:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
        description: Rental id
      tags:
      - rentals
  /v1/rentals/{id}/unlock:
    post:
      summary: 'The rider asks to unlock: reserved → unlocking'
      description: 'Idempotent. 410 when the reservation expired. The rental''s `expires_at` becomes the deadline
        of the bike''s acknowledgement and is moved to at least two long-poll windows (`LONG_POLL_MAX_S`), and at
        least 60 s, after the request, so an unlock asked for in the reservation''s last seconds can still be
        acknowledged.


        Roles: its rider.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rental'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '409':
          $ref: '#/components/responses/P409'
        '410':
          $ref: '#/components/responses/P410'
      security:
      - bearer: []
      parameters: *id004
      tags:
      - rentals
  /v1/rentals/{id}/unlocked:
    post:
      summary: 'The bike acknowledges the unlock: the ride starts now'
      description: 'Idempotent: a repeated acknowledgement of a ride that started is a 200. 409 when the rider has
        not asked to unlock, and when an operator closed the rental before the ride started (the bike must keep its
        lock closed: no rental covers a ride). 410 after the rental''s `expires_at`, whether or not the expiry sweep has run yet (the
        rental is expired by this request); the bike must then keep its lock closed.


        Roles: its bike.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rental'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '409':
          $ref: '#/components/responses/P409'
        '410':
          $ref: '#/components/responses/P410'
      security:
      - bearer: []
      parameters: *id004
      tags:
      - rentals
  /v1/rentals/{id}/cancel:
    post:
      summary: Cancel a reservation
      description: 'Idempotent. 409 once the ride has started; 410 past the reservation''s deadline, which expires it
        (whether or not the sweep has run).


        Roles: its rider, operator.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rental'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '409':
          $ref: '#/components/responses/P409'
        '410':
          $ref: '#/components/responses/P410'
      security:
      - bearer: []
      parameters: *id004
      tags:
      - rentals
  /v1/rentals/{id}/close:
    post:
      summary: Force-close an open rental
      description: 'A late lock report still completes a force-closed rental.


        Roles: operator.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rental'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '409':
          $ref: '#/components/responses/P409'
      security:
      - bearer: []
      parameters: *id004
      tags:
      - rentals
  /v1/rentals/{id}/lock:
    post:
      summary: 'Lock report: closes the rental and updates the rider''s ψ in one transaction (a parallel bike''s; a
        series bike sends no ψ and the profile is left as it was)'
      description: 'The same report again returns the first answer and changes nothing; a different report for a completed
        rental is 409. Accepted for active, lost_contact and force_closed rentals. A late report (lost_contact,
        force_closed) completes its rental but leaves the bike''s SoC, position and vehicle id alone when the bike
        has another open rental or has reported since the ride ended. 503 (with Retry-After) when another report of
        the same rider or rental got in between (`profile_version`, `lock_raced`): send it again.


        Roles: its bike.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Rental'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '404':
          $ref: '#/components/responses/P404'
        '409':
          $ref: '#/components/responses/P409'
        '413':
          $ref: '#/components/responses/P413'
        '415':
          $ref: '#/components/responses/P415'
        '422':
          $ref: '#/components/responses/P422'
        '503':
          $ref: '#/components/responses/P503'
      security:
      - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/LockReport'
      parameters: *id004
      tags:
      - rentals
  /v1/plans:
    post:
      summary: Plan the minimum-energy motor control of a ride along an elevation profile
      description: 'ems-core''s planner (A* paper; the same input and output as `fleet-sim plan --json`): the motor
        voltage schedule that covers at least `min_avg_speed_kmh` x `duration_s` metres in `duration_s` seconds with the
        least net battery energy, that energy re-simulated at 100 Hz, and with `exact` the exact optimum and the best
        constant voltage. Runs on the blocking pool; A* time grows with the route''s length (about a second per km on
        the development machine), the exact optimum''s with the duration.


        Status table: 200 the plan. 400 malformed JSON (NaN and Infinity are not JSON), unknown fields. 413 a body
        (GPX text or points) over MAX_BODY_BYTES. 422 with the planner''s explanation as `detail`: s_m not strictly
        increasing, a non-finite elevation in GPX, fewer than 2 points, grade above 35 %, GPX without track points or
        elevations, neither or both of `points` and `gpx`, a duration outside (0, 10800] s, a non-positive speed, a
        profile shorter than the distance the time budget implies, a speed the bike cannot reach, a node budget
        exhausted, an implied distance or a route (the profile''s length) over PLAN_MAX_DISTANCE_M, an altitude
        outside -500..9000 m, or `exact` with a duration over PLAN_EXACT_MAX_DURATION_S. 503 (with Retry-After) when
        PLAN_CONCURRENCY plans are already running in this process, or when the request took longer than
        REQUEST_TIMEOUT_S (the plan is then stopped, and counted in /metrics as fleetd_plans_abandoned_total).


        Roles: rider, operator (bikes: 403).'
      responses:
        '200':
          description: The plan
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/PlanReport'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '413':
          $ref: '#/components/responses/P413'
        '415':
          $ref: '#/components/responses/P415'
        '422':
          $ref: '#/components/responses/P422'
        '503':
          description: The planner is busy (PLAN_CONCURRENCY plans running); retry after the Retry-After seconds
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/PlanRequest'
      tags:
      - plans
  /v1/fleet/summary:
    get:
      summary: Fleet summary
      description: 'Roles: operator.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FleetSummary'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - name: window_s
        in: query
        required: false
        schema:
          type: number
          minimum: 60
          maximum: 2592000
          default: 86400
        description: Energy window, s
      - name: low_soc
        in: query
        required: false
        schema: *id003
        description: At-risk threshold (default LOW_SOC)
      tags:
      - fleet
  /v1/events:
    get:
      summary: Append-only vehicle event log (MDS-like)
      description: 'Page on with each page''s next_after (the id of its last event): no event is skipped or served
        twice. On SQLite the events come in id order. On PostgreSQL ids are handed out before commit, so the feed
        serves only events of transactions older than every transaction still running in the database, in
        (transaction, id) order (ids may then not increase); an event whose transaction is still open comes in a
        later page.


        Roles: operator.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/EventPage'
        '400':
          $ref: '#/components/responses/P400'
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
        '422':
          $ref: '#/components/responses/P422'
      security:
      - bearer: []
      parameters:
      - name: after
        in: query
        required: false
        schema:
          type: integer
          minimum: 0
        description: 'Cursor: the previous page''s next_after (0 or absent: from the start)'
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          maximum: 1000
          default: 100
        description: Page size
      - name: bike_id
        in: query
        required: false
        schema:
          type: string
        description: Only this bike
      - name: event_type
        in: query
        required: false
        schema:
          type: string
        description: Only this event type
      tags:
      - fleet
  /gbfs/v3/gbfs.json:
    get:
      summary: GBFS v3.0 gbfs.json
      description: 'Validates against the official GBFS v3.0 schema of this file.


        Roles: public.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/GbfsFeed'
      security: []
      tags:
      - gbfs
  /gbfs/v3/system_information.json:
    get:
      summary: GBFS v3.0 system_information.json
      description: 'Validates against the official GBFS v3.0 schema of this file.


        Roles: public.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/GbfsFeed'
      security: []
      tags:
      - gbfs
  /gbfs/v3/vehicle_types.json:
    get:
      summary: GBFS v3.0 vehicle_types.json
      description: 'Validates against the official GBFS v3.0 schema of this file.


        Roles: public.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/GbfsFeed'
      security: []
      tags:
      - gbfs
  /gbfs/v3/vehicle_status.json:
    get:
      summary: GBFS v3.0 vehicle_status.json
      description: 'Validates against the official GBFS v3.0 schema of this file.


        Roles: public.'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/GbfsFeed'
      security: []
      tags:
      - gbfs
  /dashboard:
    get:
      summary: Operator dashboard shell (HTML sign-in form and script; no data)
      description: 'Public: the page holds no data. Its script keeps the operator token in the tab''s sessionStorage
        (from the form, or from a `#token=` URL fragment, which browsers never send and the script removes at once) and
        fetches /dashboard/panel with the Authorization header every DASHBOARD_REFRESH_S seconds. A `?token=` query (the
        old way, which leaked tokens into logs) is a 400.'
      responses:
        '200':
          description: OK
          content:
            text/html:
              schema:
                type: string
        '400':
          $ref: '#/components/responses/P400'
      security: []
      tags:
      - fleet
  /dashboard/app.js:
    get:
      summary: The dashboard's script (sign-in, periodic fetch of the panel)
      description: 'Roles: public.'
      responses:
        '200':
          description: OK
          content:
            text/javascript:
              schema:
                type: string
      security: []
      tags:
      - fleet
  /dashboard/panel:
    get:
      summary: 'The dashboard''s data as an HTML fragment: SoC histogram, mean SoC over 24 h, bikes at risk, energy, open
        rentals, lost contacts'
      description: 'Roles: operator (Authorization header).'
      responses:
        '200':
          description: OK
          content:
            text/html:
              schema:
                type: string
        '401':
          $ref: '#/components/responses/P401'
        '403':
          $ref: '#/components/responses/P403'
      security:
      - bearer: []
      tags:
      - fleet
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  responses:
    P400:
      description: 'Malformed: not JSON, wrong types, missing or unknown fields, unparsable query'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P401:
      description: Missing, unknown, expired or revoked token
      headers:
        WWW-Authenticate:
          description: 'The scheme fleetd accepts (RFC 9110 §11.6.1): `Bearer realm="fleetd"`.'
          schema:
            type: string
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P403:
      description: This role may not do this (or a bike acting for another bike)
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P404:
      description: No such resource (or another rider's)
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P409:
      description: Conflicts with the current state (open rental, closed rental, different lock report)
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P410:
      description: The reservation expired
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P413:
      description: Body larger than MAX_BODY_BYTES
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P415:
      description: Body not sent as application/json
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P422:
      description: Well-formed but invalid values (NaN/Infinity-free ranges, SoC outside 0..1, negative durations, wrong ψ
        version)
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    P503:
      description: 'Transient: the database is unreachable (readiness) or busy (no connection in time, a lock or
        serialization conflict), a lock report lost the race for its rider''s profile to other reports five times
        running, or the request timed out. Every 503 carries `Retry-After: 1`; retrying is safe
        (a retried write is applied once: rental ids and idempotency keys).'
      headers:
        Retry-After:
          description: Seconds to wait before retrying (always 1).
          schema:
            type: integer
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
  schemas:
    Problem:
      type: object
      properties:
        type:
          type: string
        title:
          type: string
        status:
          type: integer
        detail:
          type: string
          description: For people; the wording may change. Clients branch on `code`.
        code:
          type: string
          description: |-
            RFC 9457 extension member: the stable name of the cause, for clients to branch on where the status
            alone does not tell the cases apart (which open rental is in the way, an expired token from a revoked
            one, a retry that is safe from one that may repeat a write). Every problem carries one. A refusal
            of the database is named after its constraint (`rentals_one_open_per_rider`); the 400, 404, 413,
            415, 422 and 500 that only say "fix the request" or "our fault" carry the generic code of their
            status (`bad_request`, `invalid`, ...). New codes may be added; a client treats an unknown one by
            its status.

            | code | status | meaning |
            | --- | --- | --- |
            | `bad_request` | 400 | The request is malformed: not JSON, wrong types, missing or unknown fields, an unparsable query or header. Fix the request. |
            | `token_missing` | 401 | No `Authorization: Bearer` token was sent. |
            | `token_unknown` | 401 | fleetd knows no such token. |
            | `token_revoked` | 401 | The token was revoked (a retired bike or rider, a stolen credential): retrying will not help, a new token must be issued. |
            | `token_expired` | 401 | The token's lifetime is over: ask for a fresh one. |
            | `wrong_role` | 403 | The token's role may not call this endpoint; the detail says who may. Checked before the query and the body are read. |
            | `not_yours` | 403 | The role may, but the bike or rental named is another bike's, or a rider named another rider. |
            | `not_found` | 404 | No such resource (or another rider's: their existence is private). |
            | `method_not_allowed` | 405 | The path exists, the method does not. |
            | `rentals_one_open_per_bike` | 409 | The bike has an open rental (another rider's reservation or ride): choose another bike. |
            | `rentals_one_open_per_rider` | 409 | The rider has an open rental already: any bike would be refused until it is closed (a lock report, a cancel, an expiry). |
            | `rentals_state_transition` | 409 | The rental's state machine does not allow this move now. |
            | `lock_report_differs` | 409 | The rental was completed by a different lock report; this one is refused for good (a retry of the same report gets the first answer, 200). |
            | `rental_not_started` | 409 | A lock report for a ride that has not started: the bike has not acknowledged an unlock. |
            | `rental_never_started` | 409 | A lock report for a rental that ended (cancelled, expired, closed) before any ride started: drop the report. |
            | `unlock_not_requested` | 409 | An unlock acknowledgement for a rental whose rider has not asked to unlock. |
            | `rental_closed` | 409 | The rental is closed; nothing more can happen to it. |
            | `rental_closed_before_ride` | 409 | An unlock acknowledgement for a rental an operator closed before the ride started: keep the lock closed. |
            | `rental_started` | 409 | A cancel of a rental whose ride has started: the lock report ends it. |
            | `bike_retired` | 409 | The bike is retired: no reservations, reports or tokens. |
            | `bike_disabled` | 409 | The bike reports a fault and cannot be reserved. |
            | `bike_unaccounted` | 409 | The bike lost contact on its last ride (or was force-closed on one) and has not reported since: its place and charge are unknown. |
            | `rider_retired` | 409 | The rider is retired: no reservations or tokens. |
            | `bike_has_open_rental` | 409 | A retirement of a bike that has an open rental. |
            | `bike_on_ride` | 409 | An idle report from a bike on a ride: its lock report ends the ride. |
            | `registrations_pkey` | 409 | A registration under this Idempotency-Key is being made by a concurrent request: retry to get its answer. |
            | `bikes_pkey` | 409 | A bike with the chosen id exists (without an Idempotency-Key nothing says the request is a retry). |
            | `riders_pkey` | 409 | A rider with the chosen id exists. |
            | `clock_not_manual` | 409 | `PUT /v1/clock` on a fleetd that runs on the system clock. |
            | `conflict` | 409 | A constraint fleetd has no name for refused the change (the detail names it): treat it as final. |
            | `reservation_expired` | 410 | The reservation expired (also the answer to the request that finds it past its deadline, which expires it). |
            | `payload_too_large` | 413 | The body is larger than MAX_BODY_BYTES. |
            | `unsupported_media_type` | 415 | The body was not sent as `application/json`. |
            | `invalid` | 422 | A value is out of range or breaks a rule; the detail names the field. |
            | `poll_window_too_long` | 422 | The long poll's `wait_s` is above this server's LONG_POLL_MAX_S (the detail gives the maximum): ask again with a shorter window. |
            | `idempotency_key_reused` | 422 | The Idempotency-Key was used before for a different request: nothing was done; a new request needs a new key. |
            | `internal` | 500 | A bug or an unexpected database failure; the details are only in the server log. |
            | `database_busy` | 503 | The database is busy (no connection in time, a lock or serialization conflict, too many clients): retry after Retry-After. |
            | `lock_raced` | 503 | A lock report lost the race for its rider's profile to other reports several times running; nothing was written: retry. |
            | `planner_busy` | 503 | Every planner permit (PLAN_CONCURRENCY) is taken: retry after Retry-After. |
            | `not_ready` | 503 | `/readyz`: the database does not answer. |
            | `timeout` | 503 | The request took longer than REQUEST_TIMEOUT_S and may have been applied: retry what is idempotent (lock reports, requests with an Idempotency-Key). |
          enum:
          - bad_request
          - token_missing
          - token_unknown
          - token_revoked
          - token_expired
          - wrong_role
          - not_yours
          - not_found
          - method_not_allowed
          - rentals_one_open_per_bike
          - rentals_one_open_per_rider
          - rentals_state_transition
          - lock_report_differs
          - rental_not_started
          - rental_never_started
          - unlock_not_requested
          - rental_closed
          - rental_closed_before_ride
          - rental_started
          - bike_retired
          - bike_disabled
          - bike_unaccounted
          - rider_retired
          - bike_has_open_rental
          - bike_on_ride
          - registrations_pkey
          - bikes_pkey
          - riders_pkey
          - clock_not_manual
          - conflict
          - reservation_expired
          - payload_too_large
          - unsupported_media_type
          - invalid
          - poll_window_too_long
          - idempotency_key_reused
          - internal
          - database_busy
          - lock_raced
          - planner_busy
          - not_ready
          - timeout
      required:
      - type
      - title
      - status
      - detail
      - code
      additionalProperties: false
      description: RFC 9457 problem details with the extension member `code`; 5xx details are never sent (503s say what to wait for).
    Status:
      type: object
      properties:
        status:
          type: string
      required:
      - status
      additionalProperties: false
    Clock:
      type: object
      properties:
        now: *id005
        mode:
          type: string
          enum:
          - system
          - manual
      required:
      - now
      - mode
      additionalProperties: false
    SetClock:
      type: object
      properties:
        now: *id005
        advance_s:
          type: number
          minimum: 0
      oneOf:
      - required:
        - now
      - required:
        - advance_s
      additionalProperties: false
      description: Exactly one of now and advance_s.
    NewToken:
      type: object
      properties:
        role:
          type: string
          enum:
          - operator
          - rider
          - bike
        rider_id:
          type: string
        bike_id:
          type: string
        expires_in_s:
          type: integer
          minimum: 1
      required:
      - role
      additionalProperties: false
    IssuedToken:
      type: object
      properties:
        id:
          type: string
        token:
          type: string
        role:
          type: string
      required:
      - id
      - token
      - role
      additionalProperties: false
    NewRider:
      type: object
      description: Every field is optional; the id is generated when absent.
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
          description: Not `.`, `..` (path segments clients resolve away) or `me` (/v1/riders/me is the caller).
        name:
          type: string
          maxLength: 200
        rider_type:
          type: string
          enum:
          - sedentary
          - fit
          - athletic
          default: fit
          description: Selects ems-core's default profile until the rider's first ride.
      additionalProperties: false
    Rider:
      type: object
      properties:
        id:
          type: string
        name:
          type: string
        rider_type:
          type:
          - string
          - 'null'
        created_at: *id005
        retired_at: &id006
          type:
          - string
          - 'null'
          format: date-time
      required:
      - id
      - name
      - rider_type
      - created_at
      - retired_at
      additionalProperties: false
    RiderCreated:
      type: object
      properties:
        rider:
          $ref: '#/components/schemas/Rider'
        token:
          type: string
        token_id:
          type: string
      required:
      - rider
      - token
      - token_id
      additionalProperties: false
    Psi:
      type: object
      properties:
        version:
          type: integer
          const: 1
        cruise_speed_mean_mps:
          type: number
          minimum: 0
          maximum: 20
          description: v̄_cruise, m/s
        cruise_speed_var_m2ps2:
          type: number
          minimum: 0
          maximum: 100
          description: σ²_cruise, m²/s²
        cruise_fraction:
          type: number
          minimum: 0
          maximum: 1
          description: ρ_cruise
        cruise_efficiency:
          type: number
          minimum: 1
          maximum: 20
          description: η̄* (mechanical / battery energy in cruise regeneration)
        alpha_start_w:
          type: number
          minimum: 0
          maximum: 1000
          description: α₂, W
        alpha_uphill_w:
          type: number
          minimum: 0
          maximum: 1000
          description: α₃, W
        beta_braking_w:
          type: number
          minimum: -1000
          maximum: 0
          description: β_braking, W
        beta_downhill_w:
          type: number
          minimum: -1000
          maximum: 0
          description: β_downhill, W
      required:
      - version
      - cruise_speed_mean_mps
      - cruise_speed_var_m2ps2
      - cruise_fraction
      - cruise_efficiency
      - alpha_start_w
      - alpha_uphill_w
      - beta_braking_w
      - beta_downhill_w
      additionalProperties: false
      description: ψ_j / ψ (CS paper Eq. 15), versioned, SI units.
    Profile:
      type: object
      properties:
        rider_id:
          type: string
        psi:
          oneOf:
          - $ref: '#/components/schemas/Psi'
          - type: 'null'
        ride_count:
          type: integer
        version:
          type: integer
        updated_at: *id006
      required:
      - rider_id
      - psi
      - ride_count
      - version
      - updated_at
      additionalProperties: false
    NewBike:
      type: object
      properties:
        id:
          type: string
          pattern: ^[A-Za-z0-9_.-]{1,64}$
          description: Not `.`, `..` (path segments clients resolve away) or `nearby` (/v1/bikes/nearby is the
            nearby search).
        bike_type:
          type: string
          enum:
          - parallel
          - series
          default: parallel
          description: 'The drivetrain: `parallel` (pedals and hub motor, the CS paper''s EMS, a RideSetpoint at unlock)
            or `series` (chainless series-hybrid: the pedals drive a generator, the motor the wheel; ems-core''s series
            EMS with SeriesParams::default(), a SeriesSetpoint at unlock). Anything else is 422.'
        soc: *id003
        lat:
          type: number
          minimum: -90
          maximum: 90
        lon:
          type: number
          minimum: -180
          maximum: 180
      required:
      - soc
      - lat
      - lon
      additionalProperties: false
    Bike:
      type: object
      properties:
        id: &id008
          type: string
        bike_type: &id009
          type: string
        state: &id010
          type: string
          enum:
          - available
          - reserved
          - in_use
          - disabled
          - lost_contact
          - retired
        soc: *id003
        lat: &id007
          type: number
        lon: *id007
        fault: &id011
          type:
          - string
          - 'null'
        last_reported: *id005
        created_at: *id005
        rental_id: &id012
          type:
          - string
          - 'null'
      required:
      - id
      - bike_type
      - state
      - soc
      - lat
      - lon
      - fault
      - last_reported
      - created_at
      - rental_id
      additionalProperties: false
    BikeCreated:
      type: object
      properties:
        bike:
          $ref: '#/components/schemas/Bike'
        token:
          type: string
        token_id:
          type: string
      required:
      - bike
      - token
      - token_id
      additionalProperties: false
    BikeDetail:
      type: object
      description: A bike with its latest SoC samples, oldest first.
      properties:
        id: *id008
        bike_type: *id009
        state: *id010
        soc: *id003
        lat: *id007
        lon: *id007
        fault: *id011
        last_reported: *id005
        created_at: *id005
        rental_id: *id012
        soc_history:
          type: array
          items:
            type: object
            properties:
              at: *id005
              soc: *id003
              source:
                type: string
                enum:
                - register
                - idle
                - lock
            required:
            - at
            - soc
            - source
            additionalProperties: false
      required:
      - id
      - bike_type
      - state
      - soc
      - lat
      - lon
      - fault
      - last_reported
      - created_at
      - rental_id
      - soc_history
      additionalProperties: false
    BikePage:
      type: object
      properties:
        bikes:
          type: array
          items:
            $ref: '#/components/schemas/Bike'
        next_after:
          type:
          - string
          - 'null'
      required:
      - bikes
      - next_after
      additionalProperties: false
    NearbyList:
      type: object
      properties:
        bikes:
          type: array
          items:
            type: object
            properties:
              bike_id:
                type: string
              bike_type:
                type: string
              lat: *id007
              lon: *id007
              soc: *id003
              distance_m: *id007
              fleet_need: *id003
              range_m:
                type:
                - number
                - 'null'
                description: ems-core's motor-only range estimate at 15 km/h; null if it cannot be computed
              assistance:
                type: object
                properties:
                  assists:
                    type: boolean
                  power_goal_w:
                    type: number
                    description: 'P̄_goal for this bike, W (negative: the ride charges it)'
                required:
                - assists
                - power_goal_w
                additionalProperties: false
            required:
            - bike_id
            - bike_type
            - lat
            - lon
            - soc
            - distance_m
            - fleet_need
            - range_m
            - assistance
            additionalProperties: false
      required:
      - bikes
      additionalProperties: false
    Commands:
      type: object
      properties:
        commands:
          type: array
          items:
            type: object
            properties:
              type:
                type: string
                const: unlock
              rental_id:
                type: string
              bike_type:
                type: string
                enum:
                - parallel
                - series
                description: Which set-point this is, the bike's own type.
              expires_at: *id005
              setpoint:
                description: A RideSetpoint for a parallel bike, a SeriesSetpoint for a series bike.
                oneOf:
                - $ref: '#/components/schemas/Setpoint'
                - $ref: '#/components/schemas/SeriesSetpoint'
            required:
            - type
            - rental_id
            - bike_type
            - expires_at
            - setpoint
            additionalProperties: false
      required:
      - commands
      additionalProperties: false
    IdleReport:
      type: object
      properties:
        soc: *id003
        lat:
          type: number
          minimum: -90
          maximum: 90
        lon:
          type: number
          minimum: -180
          maximum: 180
        fault:
          type:
          - string
          - 'null'
          pattern: ^[A-Za-z0-9_.-]{1,64}$
          description: A fault code (e.g. E1), or null when the bike is fine.
      required:
      - soc
      - lat
      - lon
      additionalProperties: false
    Route:
      type: object
      properties:
        distance_m:
          type: number
          minimum: 1
          maximum: 200000
        expected_duration_s:
          type: number
          minimum: 1
          maximum: 86400
        elevation:
          type: array
          minItems: 2
          maxItems: 10000
          items:
            type: object
            properties:
              s_m:
                type: number
                minimum: 0
              z_m: *id007
            required:
            - s_m
            - z_m
            additionalProperties: false
        gpx:
          type: string
          maxLength: 200000
      required:
      - distance_m
      - expected_duration_s
      additionalProperties: false
      description: Elevation points with strictly increasing s_m, or GPX text (not both), read by ems-core's profile
        reader (a GPX it cannot read, or a grade above 35 %, is a 422). With elevations the route shapes the set-point
        (its terrain energy against a flat road, see docs/FLEETD.md) and is bounded by PLAN_MAX_DISTANCE_M and 3 h (422
        beyond); distance_m may not run past the profile's end (more than 10 % + 50 m beyond its length is a 422).
    PlanRequest:
      type: object
      description: A route (`points` or `gpx`, not both) and a time budget with a minimum average speed.
      properties:
        points:
          type: array
          minItems: 2
          description: Elevation profile, strictly increasing s_m.
          items:
            type: object
            properties:
              s_m:
                type: number
              z_m:
                type: number
            required:
            - s_m
            - z_m
            additionalProperties: false
        gpx:
          type: string
          description: GPX 1.1 text with track (or route) points carrying <ele> elevations.
        duration_s:
          type: number
          exclusiveMinimum: 0
          maximum: 10800
        min_avg_speed_kmh:
          type: number
          exclusiveMinimum: 0
        bike:
          type: string
          enum:
          - paper
          - fleet
          default: paper
          description: The A* paper's bike (Tables 1-2) or the fleet bike.
        exact:
          type: boolean
          default: false
          description: Also compute the exact optimum and the best constant voltage (slower).
      required:
      - duration_s
      - min_avg_speed_kmh
      additionalProperties: false
    PlanControl:
      type: object
      description: Voltage knots, linear in between.
      properties:
        t_s:
          type: array
          items:
            type: number
        voltage_v:
          type: array
          items:
            type: number
      required:
      - t_s
      - voltage_v
    PlanReport:
      type: object
      description: ems-core's PlanReport; energies are net battery energies (regeneration negative) of the control
        re-simulated at 100 Hz.
      properties:
        energy_wh:
          type: number
        distance_m:
          type: number
        duration_s:
          type: number
        avg_speed_kmh:
          type: number
        nodes_expanded:
          type: integer
          minimum: 0
        nodes_generated:
          type: integer
          minimum: 0
        graph_energy_wh:
          type: number
        heuristic_start_wh:
          type: number
        control:
          $ref: '#/components/schemas/PlanControl'
        speed_mps:
          type: array
          items:
            type: number
        bike:
          type: string
          enum:
          - paper
          - fleet
        exact_energy_wh:
          type: number
        constant_energy_wh:
          type: number
        constant_voltage_v:
          type: number
        exact_control:
          $ref: '#/components/schemas/PlanControl'
      required:
      - energy_wh
      - distance_m
      - duration_s
      - avg_speed_kmh
      - nodes_expanded
      - nodes_generated
      - graph_energy_wh
      - heuristic_start_wh
      - control
      - speed_mps
      - bike
      additionalProperties: false
    ReservationRequest:
      type: object
      properties:
        bike_id:
          type: string
        rider_id:
          type: string
        route:
          $ref: '#/components/schemas/Route'
      required:
      - bike_id
      additionalProperties: false
    Setpoint:
      type: object
      description: 'ems-core''s RideSetpoint (version 1), computed at reservation with ems_core::ems::setpoint::compute_setpoint:
        P̄_goal with the per-bike correction, the SoC₀(t) reference, the initial u from Algorithm 1 and the regulator gains.
        The bike deserialises it as ems_core::ems::setpoint::RideSetpoint.'
      properties:
        version:
          type: integer
          const: 1
        goal:
          type: object
          properties:
            fleet_goal_w: &id013
              type: number
            correction_w: *id013
            power_goal_w: *id013
            saturated:
              type: boolean
          required:
          - fleet_goal_w
          - correction_w
          - power_goal_w
          - saturated
        soc_reference:
          type: object
          properties:
            soc_init:
              type: number
              minimum: 0
              maximum: 1
            power_goal_w: *id013
            capacity_wh: *id013
            cap_soc:
              type: number
              minimum: 0
              maximum: 1
          required:
          - soc_init
          - power_goal_w
          - capacity_wh
          - cap_soc
        expected_duration_s: *id013
        initial_u:
          type: array
          items: *id013
          minItems: 4
          maxItems: 4
          description: '[u1, u2, u3, u4 (m/s)]'
        bounds:
          type: object
        init:
          type: object
        gains:
          type: object
        soc_gains:
          type: object
        model_offset_w: *id013
        profile:
          $ref: '#/components/schemas/Psi'
      required:
      - version
      - goal
      - soc_reference
      - expected_duration_s
      - initial_u
      - bounds
      - init
      - gains
      - soc_gains
      - model_offset_w
      - profile
      additionalProperties: false
    SeriesSetpoint:
      type: object
      description: 'ems-core''s SeriesSetpoint (version 1), serialised with serde_json, computed at reservation with
        ems_core::series::setpoint::compute_series_setpoint for a series-hybrid bike: P̄_goal,i is the per-bike corrected
        fleet goal (E = Q_b·v_oc(0.5) = 395 Wh), T̂ the route''s expected duration or the fleet''s mean ride time, d̂ the
        route''s distance or T̂ × the rider''s ψ cruise speed mean, grades from the route''s elevations (50 m cells) or
        none (flat). The bike builds ems_core::series::system::SeriesEms from it.'
      properties:
        version:
          type: integer
          const: 1
        expected_duration_s:
          type: number
          minimum: 1
          maximum: 86400
        expected_distance_m:
          type: number
          minimum: 1
          maximum: 1000000
        motor_power_avg_w:
          type: number
        elevation_known:
          type: boolean
        soc_reference:
          type: array
          description: SoC°(d_i) − SoC(0) at 32 knots evenly spaced over 0..d̂; the first is 0, the last the ride's ΔSoC.
          items:
            type: number
            minimum: -1
            maximum: 1
          minItems: 32
          maxItems: 32
        phi1:
          type: number
        phi2:
          type: number
        omega_c_rad_per_s:
          type: number
      required:
      - version
      - expected_duration_s
      - expected_distance_m
      - motor_power_avg_w
      - elevation_known
      - soc_reference
      - phi1
      - phi2
      - omega_c_rad_per_s
      additionalProperties: false
    Receipt:
      type: object
      properties:
        distance_m: *id007
        duration_s: *id007
        ended_at: *id005
        soc_start: *id003
        soc_end: *id003
        energy_returned_wh: *id007
        assistance_wh: *id007
      required:
      - distance_m
      - duration_s
      - ended_at
      - soc_start
      - soc_end
      - energy_returned_wh
      - assistance_wh
      additionalProperties: false
    Rental:
      type: object
      properties:
        id:
          type: string
        bike_id:
          type: string
        rider_id:
          type: string
        state:
          type: string
          enum:
          - reserved
          - unlocking
          - active
          - completed
          - cancelled
          - expired
          - lost_contact
          - force_closed
        reserved_at: *id005
        expires_at: *id005
        unlock_requested_at: *id006
        started_at: *id006
        closed_at: *id006
        route:
          oneOf:
          - $ref: '#/components/schemas/Route'
          - type: 'null'
        setpoint:
          description: A RideSetpoint for a parallel bike, a SeriesSetpoint for a series bike.
          oneOf:
          - $ref: '#/components/schemas/Setpoint'
          - $ref: '#/components/schemas/SeriesSetpoint'
        receipt:
          oneOf:
          - $ref: '#/components/schemas/Receipt'
          - type: 'null'
      required:
      - id
      - bike_id
      - rider_id
      - state
      - reserved_at
      - expires_at
      - unlock_requested_at
      - started_at
      - closed_at
      - route
      - setpoint
      - receipt
      additionalProperties: false
    RentalPage:
      type: object
      properties:
        rentals:
          type: array
          items:
            $ref: '#/components/schemas/Rental'
        next_before: *id006
        next_before_id:
          type:
          - string
          - 'null'
          description: The id of the page's last rental; send it as before_id with next_before
      required:
      - rentals
      - next_before
      - next_before_id
      additionalProperties: false
    LockReport:
      type: object
      description: 'Energies are checked against the bike''s own battery E (parallel 160 Wh, series Q_b·v_oc(0.5) =
        395 Wh): |charged_wh| ≤ E, 0 ≤ assist_wh ≤ 20·E.'
      properties:
        psi:
          $ref: '#/components/schemas/Psi'
          description: ψ_j of the ride. Required from a parallel bike (422 `invalid` naming psi without it); refused
            from a series bike (422), whose chainless ride says nothing of the parallel EMS's ψ, and whose rider's
            profile a lock report leaves as it was.
        soc: *id003
        duration_s:
          type: number
          minimum: 0
          maximum: 86400
        distance_m:
          type: number
          minimum: 0
          maximum: 500000
        lat:
          type: number
          minimum: -90
          maximum: 90
        lon:
          type: number
          minimum: -180
          maximum: 180
        ended_at:
          type: string
          format: date-time
          description: Ride end by the bike's clock; more than a day (86 400 s) after fleetd's clock is a 422, as a
            broken clock would otherwise move the fleet statistics' window past every other ride; more than a day before
            the ride started is a 422 too.
        energy:
          type: object
          properties:
            charged_wh:
              type: number
              description: Net energy into the battery over the ride, Wh (negative drew charge)
            assist_wh:
              type: number
              minimum: 0
              description: Energy the motor gave the rider (series bike, the battery gave the traction motor), Wh
          required:
          - charged_wh
          - assist_wh
          additionalProperties: false
      required:
      - soc
      - duration_s
      - distance_m
      - lat
      - lon
      - ended_at
      - energy
      additionalProperties: false
    FleetSummary:
      type: object
      required:
      - as_of
      - bikes_in_service
      - soc
      - low_soc
      - bikes_below_low_soc
      - at_risk
      - energy
      - stats
      - rentals
      properties:
        as_of: *id005
        bikes_in_service:
          type: integer
        soc:
          type: object
          properties:
            mean:
              type:
              - number
              - 'null'
            median:
              type:
              - number
              - 'null'
            histogram:
              type: array
              items:
                type: object
                properties:
                  from: *id007
                  to: *id007
                  count:
                    type: integer
                required:
                - from
                - to
                - count
                additionalProperties: false
          required:
          - mean
          - median
          - histogram
          additionalProperties: false
        low_soc: *id003
        bikes_below_low_soc:
          type: integer
        at_risk:
          type: array
          items:
            type: object
            properties:
              bike_id:
                type: string
              soc: *id003
              state:
                type: string
            required:
            - bike_id
            - soc
            - state
            additionalProperties: false
        energy:
          type: object
          properties:
            window_s: *id007
            harvested_wh: *id007
            idle_drained_wh: *id007
            rides:
              type: integer
          required:
          - window_s
          - harvested_wh
          - idle_drained_wh
          - rides
          additionalProperties: false
        stats:
          type: object
          properties:
            source:
              type: string
              enum:
              - default
              - measured
            rides_per_bike_per_day: *id007
            mean_ride_s: *id007
            idle_load_w: *id007
            power_goal_w:
              type:
              - number
              - 'null'
          required:
          - source
          - rides_per_bike_per_day
          - mean_ride_s
          - idle_load_w
          - power_goal_w
          additionalProperties: false
        rentals:
          type: object
          additionalProperties:
            type: integer
          description: Rentals by state
    Event:
      type: object
      properties:
        id:
          type: integer
        vehicle_id:
          type: string
        event_type:
          type: string
          enum:
          - reservation_start
          - reservation_cancel
          - trip_start
          - trip_end
          - comms_lost
          - comms_restored
          - battery_low
          - battery_charged
          - register
          - retire
        event_type_reason:
          type:
          - string
          - 'null'
        timestamp: *id005
        trip_id:
          type:
          - string
          - 'null'
        battery_level:
          type:
          - number
          - 'null'
        lat:
          type:
          - number
          - 'null'
        lon:
          type:
          - number
          - 'null'
      required:
      - id
      - vehicle_id
      - event_type
      - event_type_reason
      - timestamp
      - trip_id
      - battery_level
      - lat
      - lon
      additionalProperties: false
    EventPage:
      type: object
      properties:
        events:
          type: array
          items:
            $ref: '#/components/schemas/Event'
        next_after:
          type: integer
      required:
      - events
      - next_after
      additionalProperties: false
    GbfsFeed:
      type: object
      properties:
        last_updated: *id005
        ttl:
          type: integer
          minimum: 0
        version:
          type: string
          const: '3.0'
        data:
          type: object
      required:
      - last_updated
      - ttl
      - version
      - data
      additionalProperties: false
